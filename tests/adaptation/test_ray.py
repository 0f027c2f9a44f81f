"""``--executor ray`` (the ``ray`` extra, which the test set-up installs): the same results as
the worker function run in this process, on a local two-CPU cluster that the test starts and
stops.

Ray is imported directly, not skipped when missing: CI installs it, so a missing or broken Ray
is a failure there, never a silent skip."""

from __future__ import annotations

import os

# Before Ray is imported: no usage report (nothing goes over the network).
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
os.environ.pop("RAY_ADDRESS", None)  # a local cluster of the test's own, never another

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import ray  # noqa: E402

from optlib.adaptation.config import for_env  # noqa: E402
from optlib.adaptation.runner import run_seeds  # noqa: E402


@pytest.fixture
def local_ray():
    # no dashboard (a web server), workers' logs kept out of the test output
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        yield
    finally:
        ray.shutdown()


def test_ray_executor_gives_the_same_results(local_ray):
    cfg = for_env(
        "craftworld",
        task="plank",
        options=["get_wood"],
        total_steps=1000,
        eval_episodes=2,
        log_every=500,
        checkpoint_every=0,
    )
    by_ray = run_seeds(cfg, [0, 1], workers=2, executor="ray")
    assert ray.cluster_resources()["CPU"] == 2  # the runner used the test's cluster
    # the same worker function run here (worker processes would only add their start-up time)
    here = run_seeds(cfg, [0, 1], workers=1)
    assert [r.config["run"]["seed"] for r in by_ray] == [0, 1]
    for a, b in zip(by_ray, here, strict=True):
        assert np.isfinite(a.metrics["final_mean_reward"])  # episodes ended: a real comparison
        assert a.metrics["final_mean_reward"] == b.metrics["final_mean_reward"]
        assert a.metrics["eval_success_rate"] == b.metrics["eval_success_rate"]
        assert repr(a.curve) == repr(b.curve)  # (repr: NaN == NaN)
