"""``KitchenVectorEnv``: N kitchens stepped together behind gymnasium's vector API.

The worlds are independent python envs (the per-step cost is dominated by per-pose caches, not
arithmetic, so there is little to vectorise); observations land in one preallocated array.
Autoreset mode: NEXT_STEP (gymnasium's default): the step after an episode ends resets that
world and returns its first observation with reward 0 and no termination.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from optlib.core.errors import InvalidInputError
from optlib.envs.kitchen.env import DEFAULT_TASK, KitchenEnv
from optlib.envs.kitchen.spec import OBS_DIM


class KitchenVectorEnv(VectorEnv):
    """``num_envs`` Kitchen envs with the same task and keyword arguments, stepped in turn.

    ## Action Space
    ``MultiDiscrete([44] * num_envs)``: each kitchen's ``KitchenEnv`` action.

    ## Observation Space
    ``Box(0, 1, (num_envs, 680), float32)``: each kitchen's ``KitchenEnv`` observation.

    ## Rewards
    Each kitchen's ``KitchenEnv`` reward: -0.002 per primitive step, +1.0 at the goal.

    ## Starting State
    ``reset(seed=s)`` resets kitchen ``i`` with seed ``s + i`` (or ``seed=[s_0, ...]``).

    ## Episode End
    Per kitchen, as ``KitchenEnv``'s (terminated at the goal, truncated at ``max_steps``);
    autoreset ``NEXT_STEP``: the step after an episode ends resets that kitchen (its action
    ignored, reward 0). ``info`` holds ``success`` and ``action_ok`` per kitchen.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, task: str = DEFAULT_TASK, **kwargs: Any) -> None:
        if int(num_envs) < 1:
            raise InvalidInputError(f"num_envs must be positive, got {num_envs}")
        self.num_envs = int(num_envs)
        kwargs.pop("render_mode", None)
        self.envs = [KitchenEnv(task, **kwargs) for _ in range(self.num_envs)]
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._obs = np.zeros((self.num_envs, OBS_DIM), dtype=np.float32)
        self._needs_reset = np.zeros(self.num_envs, dtype=bool)

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is None or isinstance(seed, (int, np.integer)):
            seeds = [None if seed is None else int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise InvalidInputError(f"{len(seeds)} seeds for {self.num_envs} envs")
        for i, (env, s) in enumerate(zip(self.envs, seeds, strict=True)):
            self._obs[i], _ = env.reset(seed=s)
        self._needs_reset[:] = False
        return self._obs.copy(), self._info(
            np.zeros(self.num_envs, bool), np.ones(self.num_envs, bool)
        )

    def _info(self, success: np.ndarray, ok: np.ndarray) -> dict[str, Any]:
        return {
            "success": success,
            "_success": np.ones(self.num_envs, bool),
            "action_ok": ok,
            "_action_ok": np.ones(self.num_envs, bool),
        }

    def step(self, actions: np.ndarray) -> tuple:
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,):
            raise InvalidInputError(f"expected {self.num_envs} actions, got shape {actions.shape}")
        rew = np.zeros(self.num_envs, dtype=np.float64)
        term = np.zeros(self.num_envs, dtype=bool)
        trunc = np.zeros(self.num_envs, dtype=bool)
        success = np.zeros(self.num_envs, dtype=bool)
        ok = np.ones(self.num_envs, dtype=bool)
        for i, env in enumerate(self.envs):
            if self._needs_reset[i]:
                self._obs[i], _ = env.reset()
                self._needs_reset[i] = False
                continue
            self._obs[i], rew[i], term[i], trunc[i], info = env.step(actions[i])
            success[i], ok[i] = info["success"], info["action_ok"]
        self._needs_reset = term | trunc
        return self._obs.copy(), rew, term, trunc, self._info(success, ok)

    def close_extras(self, **kwargs: Any) -> None:
        self.envs = []


def make_vector(num_envs: int, task: str = DEFAULT_TASK, **kwargs: Any) -> gym.vector.VectorEnv:
    """Shorthand for ``KitchenVectorEnv(num_envs, task, **kwargs)``."""
    return KitchenVectorEnv(num_envs, task, **kwargs)
