"""``--executor ray`` (the optional ``ray`` extra): the same results as worker processes.

Skipped where Ray is not installed (CI installs only the dev extra)."""

from __future__ import annotations

import pytest

from optlib.adaptation.config import for_env
from optlib.adaptation.runner import run_seeds

ray = pytest.importorskip("ray")


def test_ray_executor_matches_processes():
    cfg = for_env(
        "craftworld",
        task="plank",
        options=["get_wood"],
        total_steps=1000,
        eval_episodes=2,
        log_every=500,
        checkpoint_every=0,
    )
    try:
        by_ray = run_seeds(cfg, [0, 1], workers=2, executor="ray")
    finally:
        ray.shutdown()
    by_process = run_seeds(cfg, [0, 1], workers=2)
    for a, b in zip(by_ray, by_process, strict=True):
        assert a.metrics["final_mean_reward"] == b.metrics["final_mean_reward"]
        assert a.metrics["eval_success_rate"] == b.metrics["eval_success_rate"]
