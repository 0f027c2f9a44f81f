"""Every script in experiments/ runs end to end with a tiny budget (so none can rot unseen).

Each is run as a user runs it (``python experiments/NAME.py ARGS``) in a subprocess, with
``OPTLIB_EXPERIMENT_EPISODES`` cutting its evaluation episodes (``BC_UPDATES`` the imitation
bound's minibatches); its JSON output is checked.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = {
    "base_distance.py": ["300"],
    "base_imitation_bound.py": ["1", "2", "2", "0", "plain", "bridge"],
    "base_sharpness.py": ["300"],
    "batched_field.py": ["bridge", "12"],
    "bootstrap_terms.py": ["300", "1"],
    "bridge_legs.py": ["300", "1", "{tmp}"],
    "diagnose_loops.py": ["300", "noop"],
    "fixed_orders.py": ["3"],
    "kind_embedding.py": ["4", "plank", "get_wood", "300", "0"],
    "observation_extras.py": ["facing", "plank", "get_wood", "300", "default"],
    "profile_hierarchical.py": ["300"],
    "run_digest.py": ["300", "300"],
    "first_layer_sums.py": ["600"],
    "neural_batch.py": ["12", "2"],
    "smdp_batched.py": ["300", "1", "4"],
    "speed_against.py": ["{python}", "300", "3"],
    "steps_excess.py": ["300", "1", "{tmp}"],
    "torch_threads.py": ["300", "2"],
    "tried_rule.py": ["300", "1", "{tmp}"],
}


def test_every_script_is_covered():
    assert sorted(p.name for p in (ROOT / "experiments").glob("*.py")) == sorted(SCRIPTS)


@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_script_runs_with_a_tiny_budget(script, tmp_path):
    env = {**os.environ, "OPTLIB_EXPERIMENT_EPISODES": "3", "BC_UPDATES": "20"}
    args = [
        a.replace("{tmp}", str(tmp_path)).replace("{python}", sys.executable)
        for a in SCRIPTS[script]
    ]
    proc = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / script), *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout)
    assert out["steps" if "steps" in out else "task"]  # the run's own settings come back
    if script == "torch_threads.py":  # same seed, same thread count: the same run
        assert out["repeatable"] and len(out["seconds_two_threads"]) == 2
        assert out["best_one_over_two"] > 0
    if script == "run_digest.py":  # a digest per agent, of the steps asked for
        for agent in ("flat", "hierarchical"):
            assert out[agent]["steps"] >= 300 and len(out[agent]["digest"]) == 16
    if script == "profile_hierarchical.py":  # the three first layers compute the same sums
        assert out["top_ops"] and out["first_layer"]["max_abs_difference"] < 1e-4
        assert all(out["first_layer"][k] > 0 for k in ("dense_us", "first_layer_us"))
        assert out["first_layer"]["embedding_bag_us"] > 0
        stacked = out["stacked_seeds"]  # the stacked seeds compute each seed's own network
        assert stacked["seeds"] == 5 and stacked["max_abs_difference"] < 1e-4
        assert stacked["separate_us_per_seed"] > 0 and stacked["stacked_us_per_seed"] > 0
    if script == "first_layer_sums.py":  # the sums are the dense products' function
        for part in ("products", "products_acting"):
            assert out[part]["max_abs_difference"] < 1e-4 and out[part]["find_nonzeros_us"] > 0
        assert out["distinct_rows"]["same_bits"] and out["calls_per_rollout"]["into_c"] > 0
        assert 0 < out["batch"]["nonzeros_per_row"] < out["batch"]["touched_columns"]
    if script == "speed_against.py":  # against itself: every run the same, both sides timed
        figures = out["figures"]
        assert set(figures) == {"options_only", "no_base", "base", "search_plank", "search_bridge"}
        assert all(f["same_result"] and f["old_seconds"] > 0 for f in figures.values())
    if script == "smdp_batched.py":  # both sides timed, the same run each way
        assert [r["agent"] for r in out["rows"]] == ["default", "options"]
        assert all(r["same_result"] and r["batched_steps_per_s"] > 0 for r in out["rows"])
    if script == "batched_field.py":  # the batched field is the same field
        assert out["same_distances"] and set(out["per_world_us"]) >= {"bitset", "numpy_10"}
    if script == "steps_excess.py":  # every base row, each split beside the option-first bound
        assert [r["row"] for r in out["rows"]] == [1, 2, 6]
        assert all(r["option_first"] >= 1.0 and len(r["per_seed"]) == 1 for r in out["rows"])
    if script == "base_imitation_bound.py":  # the teacher walks the search's paths
        assert out["teacher"]["success"] == 1.0 and out["teacher"]["ratio"] >= 1.0
        # bridge's last leg is teleported, so its +1 comes discounted: R_av below 1
        assert out["task"] == "bridge" and 0.5 < out["teacher"]["rav"] < 1.0
        assert 0.0 <= out["aliased_share"] <= 1.0 and len(out["iterations"]) == 2
    if script == "bridge_legs.py":  # no part beats the search's shortest
        for p in out["per_seed"]:
            if p["split"]:
                assert p["with_its_iron_shortest"] >= p["after_wood_shortest"]
                assert p["base_steps"] + p["last_leg"] >= p["with_its_iron_shortest"]
                assert p["last_leg"] >= p["from_handover_shortest"]
    if script == "fixed_orders.py":  # no single order beats choosing per world
        for row in out["rows"]:
            assert row["orders"] and all(
                o["return"] <= row["per_world"]["return"] + 1e-9 for o in row["orders"]
            )
            assert row["best_order_rav"] == max(o["rav"] for o in row["orders"])
    if script in ("diagnose_loops.py", "base_distance.py"):
        counted = sum(v for k, v in out.items() if k in ("success", "repeat", "oscillate", "other"))
        assert counted == 3 or out.get("solved", 0) + out.get("failed", 0) == 3
