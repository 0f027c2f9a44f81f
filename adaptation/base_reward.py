"""The reward the base network learns from: one function, one branch per rule.

Adding a rule: a branch here, its name in ``adaptation.config.BASE_REWARDS``, and a test in
``tests/adaptation/test_base_reward.py``.
"""

from __future__ import annotations

import numpy as np

from optlib.core.errors import InvalidInputError


def base_rewards(
    rule: str,
    rewards: np.ndarray,
    discounts: np.ndarray,
    terminated: np.ndarray,
    v_high: np.ndarray,
    v_high_next: np.ndarray,
    missing_last: bool = False,
) -> np.ndarray:
    """The reward the base network learns from, per decision.

    * ``shaping`` (default): ``r + discount * V_high(s') - V_high(s)`` - potential-based shaping
      with the high-level value (Ng et al. 1999). It does not depend on where the base network
      sits in the recipe: a segment's summed shaped reward is the high-level advantage of what the
      segment achieved, whether the task's reward comes inside the segment or after it.
    * ``thesis``: the thesis's two cases - ``r + V_high(s')`` when an intermediate option is
      missing, plain ``r`` when the last one is (``missing_last``); needs to know which is missing.
    * ``true``: the env reward alone.

    ``V_high(s')`` counts as 0 where the episode terminated.
    """
    r = np.asarray(rewards, dtype=np.float32)
    alive = 1.0 - np.asarray(terminated, dtype=np.float32)
    if rule == "shaping":
        return r + discounts * alive * v_high_next - v_high
    if rule == "thesis":
        return r if missing_last else r + alive * v_high_next
    if rule == "true":
        return r
    raise InvalidInputError(f"unknown base reward rule {rule!r}")
