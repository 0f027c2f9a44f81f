"""One definition of each learning figure: success, windowed means, steps to a level.

The trainer, the experiments and the streams all read these, so a table's "success" or
"steps to 0.9" means the same thing wherever it is printed:

* an episode **succeeds** when its env says so (``info["success"]`` or ``info["goal_reached"]``),
  else when it terminated with a positive reward (:func:`is_success`; :func:`successes` for a
  batch of worlds);
* a logged **window** holds the episodes that ended in the last ``window`` training steps, and
  it counts for a *steps to X* figure only with at least :data:`MIN_EPISODES` of them (the first
  windows of long-episode tasks hold a handful of lucky episodes);
* **steps to X** is the first logged step whose window reached X (:func:`first_step_at`), and
  **steps to stay at X** the first logged step from which every later counted window stays at or
  above X (:func:`first_step_staying_at`). ``None`` means never within the run: a censored
  value, which a table prints as such and a plot never draws as a measurement.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

MIN_EPISODES = 30
"""Finished episodes a logged window needs to count for ``steps to X``."""


def is_success(terminated: bool, env_reward: float, info: Mapping[str, Any]) -> bool:
    """Whether an episode that just ended reached its goal (see the module docstring)."""
    for key in ("success", "goal_reached"):
        if key in info:
            return bool(info[key])
    return bool(terminated and env_reward > 0)


def successes(
    ended: np.ndarray, terminated: np.ndarray, env_rewards: np.ndarray, info: Mapping[str, Any]
) -> np.ndarray:
    """:func:`is_success` over a batch of worlds (``info`` of arrays over them, gymnasium's
    vector form): the episodes that ended in this step and reached their goal. A world reset
    in the same step (same-step autoreset) is judged by its ended episode's
    ``info["final_info"]``, not by the new episode's."""
    src = info.get("final_info", info)
    for key in ("success", "goal_reached"):
        if key in src:
            return np.asarray(ended, bool) & np.asarray(src[key], bool)
    return np.asarray(ended, bool) & np.asarray(terminated, bool) & (np.asarray(env_rewards) > 0)


def _counted(row: Mapping[str, float], key: str, min_episodes: int) -> float | None:
    v = row.get(key, float("nan"))
    if row.get("episodes", 0) < min_episodes or not math.isfinite(v):
        return None
    return float(v)


def first_step_at(
    rows: Sequence[Mapping[str, float]],
    key: str,
    level: float,
    min_episodes: int = MIN_EPISODES,
) -> int | None:
    """The first logged step whose windowed ``key`` reached ``level`` (None: never)."""
    for row in rows:
        v = _counted(row, key, min_episodes)
        if v is not None and v >= level:
            return int(row["step"])
    return None


def first_step_staying_at(
    rows: Sequence[Mapping[str, float]],
    key: str,
    level: float,
    min_episodes: int = MIN_EPISODES,
) -> int | None:
    """The first logged step from which every counted window's ``key`` stays >= ``level``
    to the end of the run (None: the last counted window is below it, or there is none)."""
    first = None
    for row in rows:
        v = _counted(row, key, min_episodes)
        if v is None:
            continue
        if v >= level:
            first = int(row["step"]) if first is None else first
        else:
            first = None
    return first


def steps_to_fraction(
    rows: Sequence[Mapping[str, float]], final: float, fraction: float, key: str = "mean_reward"
) -> int | None:
    """The first logged step whose windowed ``key`` reached ``fraction`` of ``final``."""
    if not math.isfinite(final) or final <= 0:
        return None
    return first_step_at(rows, key, fraction * final)


def mean_or_none(values: Iterable[float | None]) -> float | None:
    """The mean of the values that are not None (None if none is): censored ones are left out,
    so a caller reports how many were censored beside it."""
    vals = [float(v) for v in values if v is not None]
    return sum(vals) / len(vals) if vals else None
