"""The env bench helpers (small budgets: speed targets are checked by `optlib bench env`)."""

from __future__ import annotations

import pytest

from optlib.core.errors import InvalidInputError
from optlib.envs.bench import bench_craftworld


def test_bench_craftworld_reports_every_figure():
    out = bench_craftworld(steps=300, sizes=(1, 8))
    assert out["env"] == "craftworld" and out["single"]["steps"] == 300
    assert [b["num_envs"] for b in out["batched"]] == [1, 8]
    assert all(b["steps_per_s"] > 0 for b in out["batched"])
    assert out["targets"] == {"single_steps_per_s": 30_000, "batched_1024_steps_per_s": 1_000_000}
    assert set(out["meets_targets"]) == {"single"}
    assert out["machine"]["versions"]["numpy"]
    for mode in ("teleport", "primitive"):
        smdp = out["smdp"][mode]
        assert smdp["smdp_steps"] > 0 and smdp["primitive_steps_per_s"] >= smdp["smdp_steps_per_s"]


def test_bench_bad_input():
    with pytest.raises(InvalidInputError, match="steps"):
        bench_craftworld(steps=0)
    with pytest.raises(InvalidInputError, match="batch sizes"):
        bench_craftworld(steps=10, sizes=(0,))
