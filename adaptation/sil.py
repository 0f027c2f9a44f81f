"""Self-imitation (Oh et al., 2018, "Self-Imitation Learning") for the base network: a replay
of its own decisions from finished episodes, each with the return that actually followed.

Why: A2C learns from each sample once. Where a memoryless base network has all but stopped trying
an action (USE beside the workshop, a way round an obstacle), the rare episodes in which it did
and finished fast are forgotten after one update. Self-imitation keeps them and pushes the policy
towards the actions whose returns beat the current value estimate, ``(R - V(s))+``, leaving worse
ones alone (the paper relates it to lower-bound soft Q-learning: it only ever imitates the
better than expected).

:class:`SelfImitationBuffer` keeps what the collect loop played per env until the episode ends,
then stores every base decision of an episode that terminated with its discounted return-to-go
(the SMDP's: an option's reward already discounted inside it, ``gamma**duration`` between
decisions). ``AugmentedAgent.sil_update`` samples it (its own RNG, checkpointed with it by
:meth:`SelfImitationBuffer.state_dict`, so a resumed run samples what an unbroken one does).
"""

from __future__ import annotations

from typing import Any

import numpy as np


class SelfImitationBuffer:
    """A ring buffer of ``capacity`` base decisions: obs (float16), action, mask, return."""

    def __init__(
        self, num_envs: int, obs_dim: int, n_actions: int, capacity: int, seed: int
    ) -> None:
        self.capacity = int(capacity)
        self.obs = np.zeros((self.capacity, obs_dim), dtype=np.float16)
        self.actions = np.zeros(self.capacity, dtype=np.int64)
        self.masks = np.ones((self.capacity, n_actions), dtype=bool)
        self.returns = np.zeros(self.capacity, dtype=np.float32)
        self.size = 0
        self.pos = 0
        self.rng = np.random.default_rng([seed, 0x5111])
        self._pending: list[list[tuple]] = [[] for _ in range(num_envs)]

    def record(
        self,
        env: int,
        obs: np.ndarray,
        base_action: int,
        base_mask: np.ndarray | None,
        reward: float,
        discount: float,
    ) -> None:
        """One SMDP decision of env ``env``: ``base_action`` -1 where an option was chosen."""
        self._pending[env].append((obs, int(base_action), base_mask, float(reward), discount))

    def end_episode(self, env: int, terminated: bool) -> None:
        """Env ``env``'s episode is over: a terminated one's base decisions join the replay
        (a truncated one's return is cut off by the time limit, so it is dropped)."""
        steps, self._pending[env] = self._pending[env], []
        if not terminated:
            return
        g = 0.0
        out = []
        for obs, a, mask, r, disc in reversed(steps):
            g = r + disc * g
            if a >= 0:
                out.append((obs, a, mask, g))
        for obs, a, mask, g in reversed(out):
            i = self.pos
            self.obs[i] = obs
            self.actions[i] = a
            self.masks[i] = True if mask is None else mask
            self.returns[i] = g
            self.pos = (i + 1) % self.capacity
            self.size = min(self.size + 1, self.capacity)

    def sample(self, batch: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """``(obs float32, actions, masks, returns)`` of ``batch`` uniform draws; None if empty."""
        if self.size == 0:
            return None
        idx = self.rng.integers(0, self.size, size=batch)
        return (
            self.obs[idx].astype(np.float32),
            self.actions[idx],
            self.masks[idx],
            self.returns[idx],
        )

    # -- checkpoints -------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The replay, its generator and the unfinished episodes, as plain data (JSON values and
        numpy arrays; ``adaptation.checkpoint``)."""
        return {
            **_obs_state(self.obs[: self.size]),
            "actions": self.actions[: self.size],
            "masks": self.masks[: self.size],
            "returns": self.returns[: self.size],
            "pos": self.pos,
            "rng": dict(self.rng.bit_generator.state),
            "pending": [_pending_state(steps, self.obs.shape[1]) for steps in self._pending],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Put :meth:`state_dict` back (into a buffer made with the same sizes)."""
        size = len(state["actions"])
        if size > self.capacity or len(state["pending"]) != len(self._pending):
            raise ValueError("self-imitation state of another size")
        self.size, self.pos = size, int(state["pos"])
        if "obs_bits" in state:
            self.obs[:size] = np.unpackbits(state["obs_bits"], axis=1, count=self.obs.shape[1])
        else:
            self.obs[:size] = state["obs"]
        self.actions[:size] = state["actions"]
        self.masks[:size] = state["masks"]
        self.returns[:size] = state["returns"]
        self.rng.bit_generator.state = state["rng"]
        self._pending = [_pending_steps(p) for p in state["pending"]]


_ONE = np.float16(1.0).view(np.uint16)


def _obs_state(obs: np.ndarray) -> dict[str, np.ndarray]:
    """The stored observations for a checkpoint: one bit each where every value is 0 or 1 (a
    CraftWorld replay: 2.6 MB for 10,000 rows instead of 42), else
    as they are."""
    bits = obs.view(np.uint16)
    nonzero = bits != 0
    if (bits[nonzero] == _ONE).all():  # only +0.0 and 1.0
        return {"obs_bits": np.packbits(nonzero, axis=1)}
    return {"obs": obs}


def _pending_state(steps: list[tuple], obs_dim: int) -> dict[str, Any]:
    # One array per field instead of one per decision (an episode holds up to 100s of them).
    masks = [m for _, _, m, _, _ in steps if m is not None]
    return {
        "obs": np.array([s[0] for s in steps]) if steps else np.zeros((0, obs_dim), np.float32),
        "actions": [s[1] for s in steps],
        "has_mask": [s[2] is not None for s in steps],
        "masks": np.array(masks, dtype=bool).reshape(len(masks), -1) if masks else None,
        "rewards": [s[3] for s in steps],
        "discounts": [s[4] for s in steps],
    }


def _pending_steps(state: dict[str, Any]) -> list[tuple]:
    masks = iter(state["masks"] if state["masks"] is not None else ())
    return [
        (obs, int(a), next(masks) if has else None, float(r), d)
        for obs, a, has, r, d in zip(
            state["obs"],
            state["actions"],
            state["has_mask"],
            state["rewards"],
            state["discounts"],
            strict=True,
        )
    ]
