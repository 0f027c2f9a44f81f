"""The agents that ``optlib bench train`` measures, and how it makes one benchmark run.

Shared by the speed runs (:mod:`optlib.adaptation.bench`), the floors under them
(:mod:`optlib.adaptation.bench_floors`) and the speed experiments in ``experiments/``.
"""

from __future__ import annotations

from typing import Any

from optlib.adaptation.config import DEFAULT_PRESET, for_env, preset
from optlib.adaptation.trainer import Trainer

HIERARCHICAL_OPTIONS = ["get_wood"]
EXTENSIONS: dict[str, Any] = preset(DEFAULT_PRESET, "craftworld")
"""The hierarchical agent users train: the default preset (a Table 2 base row with the best
settings: ``tuned`` + symmetric base network + self-imitation + move-back and revisit masks)."""

TARGETS = {"optlib_hierarchical / sb3_a2c": 5.0, "optlib_flat_a2c / sb3_a2c": 8.0}


def make_trainer(
    task: str,
    steps: int,
    options: list[str],
    base_reward: str,
    batched: bool = False,
    fused: bool = True,
    extra: dict[str, Any] | None = None,
    smdp_batched: bool | None = None,
) -> Trainer:
    """A benchmark run: no evaluation, no checkpoints, one log row."""
    cfg = for_env(
        "craftworld",
        task=task,
        options=options,
        base=True,
        base_reward=base_reward,
        total_steps=steps,
        eval_episodes=0,
        log_every=max(steps, 1),
        checkpoint_every=0,
        **(extra or {}),
    )
    return Trainer(cfg, batched=batched, fused=fused, smdp_batched=smdp_batched)
