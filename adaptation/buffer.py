"""Rollout storage, separate from the learning algorithm.

One rollout = ``T`` SMDP decisions of ``N`` envs. Every step keeps its *own* next observation
(``next_obs``): the observation the next decision is made from, or - where the episode ended - the
final observation of that episode (before the env was reset). Values are computed from these at
update time, so truncated episodes bootstrap from their real last state.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class OptionTrace:
    """The primitive actions that one option played (primitive mode), for off-policy learning."""

    obs: np.ndarray
    """``[d, obs_dim]`` observation before each action."""
    actions: np.ndarray
    """``[d]`` primitive actions."""
    behaviour_probs: np.ndarray
    """``[d]`` probability the option gave each played action (mu(a|s); 1 for deterministic)."""
    end_obs: np.ndarray
    """Observation after the last action."""
    reward: float
    """Undiscounted env reward of the run; CraftWorld pays it on the last action."""
    terminated: bool
    """The episode terminated on the last action."""


@dataclass
class RolloutBuffer:
    """Fixed-size arrays ``[T, N, ...]`` for one rollout of the augmented agent."""

    T: int
    N: int
    obs_dim: int
    n_choices: int = 1
    """High-level choices (K options + the base); sizes ``masks``."""
    n_actions: int = 1
    """Primitive actions of the base network; sizes ``base_masks``."""
    obs: np.ndarray = field(init=False)
    next_obs: np.ndarray = field(init=False)
    choices: np.ndarray = field(init=False)
    """High-level choice ``0..K`` (``K`` = the base network)."""
    base_actions: np.ndarray = field(init=False)
    """Primitive action the base network played (-1 where it was not picked)."""
    rewards: np.ndarray = field(init=False)
    """Discounted reward of the decision (an option: sum over its duration)."""
    discounts: np.ndarray = field(init=False)
    """``gamma ** duration`` of the decision."""
    durations: np.ndarray = field(init=False)
    """Primitive steps the decision took (1 for the base network)."""
    terminated: np.ndarray = field(init=False)
    truncated: np.ndarray = field(init=False)
    masks: np.ndarray = field(init=False)
    """Which high-level choices were available at each decision (all True unless masked)."""
    base_masks: np.ndarray = field(init=False)
    """Which primitive actions the base network could play (all True unless masked)."""
    traces: list[OptionTrace] = field(init=False)
    last_masks: np.ndarray | None = field(init=False, default=None)
    """The high-level choices available after the rollout's last decision ``[N, K+1]`` (None
    unless the collector masks): what the base's bootstrap there may be weighted by."""
    pos: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        T, N, D = self.T, self.N, self.obs_dim
        self.obs = np.zeros((T, N, D), dtype=np.float32)
        self.next_obs = np.zeros((T, N, D), dtype=np.float32)
        self.choices = np.zeros((T, N), dtype=np.int64)
        self.base_actions = np.full((T, N), -1, dtype=np.int64)
        self.rewards = np.zeros((T, N), dtype=np.float32)
        self.discounts = np.ones((T, N), dtype=np.float32)
        self.durations = np.ones((T, N), dtype=np.int64)
        self.terminated = np.zeros((T, N), dtype=np.float32)
        self.truncated = np.zeros((T, N), dtype=np.float32)
        self.masks = np.ones((T, N, self.n_choices), dtype=bool)
        self.base_masks = np.ones((T, N, self.n_actions), dtype=bool)
        self.traces = []
        self.pos = 0

    def reset(self) -> None:
        self.base_actions.fill(-1)
        self.traces = []
        self.last_masks = None
        self.pos = 0

    @property
    def full(self) -> bool:
        return self.pos >= self.T

    @property
    def episode_ends(self) -> np.ndarray:
        return np.maximum(self.terminated, self.truncated)

    def next_is_next_obs(self) -> np.ndarray:
        """``[T, N]`` bool: where ``next_obs[t]`` is the observation stored at ``t + 1``, so a
        value of it is already known from ``obs``. By the buffer's contract (module docstring)
        that is every step but the last and those where an episode ended."""
        same = np.zeros((self.T, self.N), dtype=bool)
        same[:-1] = self.episode_ends[:-1] == 0
        return same

    def add(
        self,
        obs: np.ndarray,
        choices: np.ndarray,
        base_actions: np.ndarray,
        rewards: np.ndarray,
        discounts: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
        durations: np.ndarray | None = None,
        masks: np.ndarray | None = None,
        base_masks: np.ndarray | None = None,
    ) -> None:
        """Store one decision of every env (``next_obs``: final obs where an episode ended)."""
        t = self.pos
        if t >= self.T:
            raise IndexError("rollout buffer is full")
        self.obs[t] = obs
        self.choices[t] = choices
        self.base_actions[t] = base_actions
        self.rewards[t] = rewards
        self.discounts[t] = discounts
        self.next_obs[t] = next_obs
        self.terminated[t] = terminated
        self.truncated[t] = truncated
        if durations is not None:
            self.durations[t] = durations
        if masks is not None:
            self.masks[t] = masks
        if base_masks is not None:
            self.base_masks[t] = base_masks
        self.pos += 1
