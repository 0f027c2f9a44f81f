"""The env bench helpers (small budgets: speed targets are checked by `optlib bench env`)."""

from __future__ import annotations

import pytest

from optlib.core.errors import InvalidInputError
from optlib.envs.bench import bench_craftworld


def test_bench_craftworld_reports_every_figure():
    out = bench_craftworld(steps=300, sizes=(1, 8), smdp_sizes=(4,))
    assert out["env"] == "craftworld" and out["single"]["steps"] == 300
    assert [b["num_envs"] for b in out["batched"]] == [1, 8]
    assert all(b["steps_per_s"] > 0 for b in out["batched"])
    assert out["targets"] == {"single_steps_per_s": 30_000, "batched_1024_steps_per_s": 1_000_000}
    assert set(out["meets_targets"]) == {"single"}
    assert out["machine"]["versions"]["numpy"]
    for mode in ("teleport", "primitive"):
        smdp = out["smdp"][mode]
        assert smdp["smdp_steps"] > 0 and smdp["primitive_steps_per_s"] >= smdp["smdp_steps_per_s"]
    (row,) = out["smdp_batched"]  # the batched SMDP layer against as many single envs
    assert row["num_envs"] == 4 and row["decisions"] >= 120
    assert row["batched_decisions_per_s"] > 0 and row["batched_over_single"] > 0


def test_bench_kitchen_reports_the_recipe_figures():
    from optlib.envs.kitchen.api import bench

    out = bench(steps=400, sizes=(1,))
    assert out["env"] == "kitchen" and out["single"]["steps"] == 400
    assert out["resets_per_s"] > 0 and out["teleport_options_per_s"] > 0
    assert set(out["primitive_recipe_steps_per_s"]) == {"new_kitchen", "fixed_kitchen"}
    assert all(v > 0 for v in out["primitive_recipe_steps_per_s"].values())
    assert out["teleport_recipe_decisions_per_s"]["new_kitchen"] > 0


def test_bench_bad_input():
    with pytest.raises(InvalidInputError, match="steps"):
        bench_craftworld(steps=0)
    with pytest.raises(InvalidInputError, match="batch sizes"):
        bench_craftworld(steps=10, sizes=(0,))
