"""``optlib bench train`` on a tiny budget: every figure the docs quote is in its output."""

from __future__ import annotations

import json

from optlib.cli.main import main


def test_bench_train_reports_speeds_phases_and_the_sqrt_figures(capsys):
    args = ["bench", "train", "--steps", "500", "--no-sb3", "--repeats", "2", "--json"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    agents = out["agents"]
    assert set(agents) == {
        "optlib_flat_a2c",
        "optlib_flat_a2c_autograd",
        "optlib_hierarchical",
        "optlib_hierarchical_thesis",
        "optlib_hierarchical_smdp_batched",  # the default agent on the batched SMDP layer
    }
    for a in agents.values():
        assert a["steps"] >= 500 and a["steps_per_second"] > 0
    assert len(agents["optlib_flat_a2c"]["runs_steps_per_second"]) == 2
    assert out["fused_vs_autograd"] > 0
    ph = out["optlib_flat_a2c_phases"]
    assert ph["rollouts"] == 10 and ph["collect_ms"] > 0 and ph["update_ms"] > 0
    assert 0 < ph["env_ms"] + ph["act_ms"] < ph["collect_ms"] and ph["act_ms"] > 0
    assert ph["components_ms"] == ph["env_ms"] + ph["act_ms"] + ph["update_ms"]
    assert "components_over_target" not in ph  # SB3 skipped: no target
    assert ph["input_columns"] == 2091
    assert 0 < ph["columns_per_action"] <= ph["columns_per_rollout"] < 2091
    sq = out["sqrt_on_zeros"]
    assert sq["values"] == 2091 * 64
    assert all(sq[k] > 0 for k in sq)
    assert out["speedup_vs_sb3"] is None  # SB3 skipped
    # the agent users train: [get_wood] + base with the extensions on
    assert out["hierarchical_options"] == ["get_wood"]
    ext = out["hierarchical_extensions"]
    assert ext["symmetric.enabled"] and ext["sil.enabled"] and ext["masks.backtrack"]
    assert ext["passes.epochs"] == 2 and ext["masks.unavailable"]
    assert out["targets"] == {
        "optlib_hierarchical / sb3_a2c": 5.0,
        "optlib_flat_a2c / sb3_a2c": 8.0,
    }
    assert set(out["targets"]) <= set(out["ratios"])
    assert all(v is None for v in out["ratios"].values())  # SB3 skipped: no ratio
    assert out["smdp_batched_over_single"] > 0
    for key in (
        "optlib_hierarchical_phases",
        "optlib_hierarchical_thesis_phases",
        "optlib_hierarchical_smdp_batched_phases",
    ):
        hp = out[key]
        assert hp["rollouts"] >= 2 * 10
        parts = ("forward_ms", "backward_ms", "optimizer_ms")
        assert all(hp[k] > 0 for k in ("collect_ms", "act_ms", "env_ms", *parts))
        assert abs(sum(hp[k] for k in parts) - hp["update_ms"]) < 1e-6 * hp["update_ms"]
        assert hp["act_ms"] + hp["env_ms"] + hp["option_resolution_ms"] < hp["collect_ms"]
    assert out["optlib_hierarchical_thesis_phases"]["option_resolution_ms"] > 0
    floor = out["optlib_hierarchical_op_floor"]
    assert floor["torch_calls_per_rollout"] > 100 and floor["us_per_cheapest_call"] > 0
    expected = floor["torch_calls_per_rollout"] * floor["us_per_cheapest_call"] / 1e3
    assert abs(floor["floor_ms_per_rollout"] - expected) < 1e-9 * expected
    assert "target_ms_per_rollout" not in floor  # SB3 skipped: no target to compare with
    ar = out["optlib_hierarchical_arithmetic_floor"]
    # the default agent's products (symmetric base network: 8 views, two passes, self-imitation)
    # are many times the flat agent's, its wide first layers summed over the nonzeros (counted
    # in), and both floors are their multiply-adds at the peak rate
    assert ar["macs_per_rollout"] > 4 * ar["flat_macs_per_rollout"] > 0
    assert 0 < ar["sparse_adds_per_rollout"] < ar["macs_per_rollout"] / 2
    assert ar["peak_macs_per_second"] == max(
        ar["peak_torch_one_thread"], ar["peak_numpy_one_thread"]
    )
    for key, macs in (("floor", "macs"), ("flat_floor", "flat_macs")):
        expected = 1e3 * ar[f"{macs}_per_rollout"] / ar["peak_macs_per_second"]
        assert abs(ar[f"{key}_ms_per_rollout"] - expected) < 1e-9 * expected
    assert "floor_over_target" not in ar
    # the products themselves, replayed back to back: slower than the peak rate allows
    assert ar["replay_products_per_rollout"] >= 50
    assert ar["replay_ms_per_rollout"] > ar["floor_ms_per_rollout"] > 0
    assert ar["flat_replay_ms_per_rollout"] > ar["flat_floor_ms_per_rollout"] > 0
    assert main(["bench", "train", "--steps", "500", "--no-sb3", "--repeats", "1"]) == 0
    text = capsys.readouterr().out
    assert "flat A2C per rollout: collect" in text and "numpy on zeros" in text
    assert "fused / autograd" in text and "torch calls x" in text and "multiply-adds at" in text


def test_the_sb3_baseline_leaves_no_folder_behind(tmp_path, monkeypatch):
    """SB3's default logger makes an empty ``SB3-<date>`` folder in the temp dir per run."""
    import tempfile

    import pytest

    pytest.importorskip("stable_baselines3")
    from optlib.adaptation.bench import _sb3

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    assert _sb3("plank", 100)["steps"] >= 100
    assert list(tmp_path.glob("SB3-*")) == []
