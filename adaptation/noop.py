"""Masking a primitive action that is known to do nothing: the one that just did nothing.

A memoryless policy over an aliased observation can loop: in CraftWorld, pushing into a wall or
USE on a cell that cannot be used leaves the observation unchanged (the agent's facing is not
observed), the policy sees the same input, picks the same action again, and the episode runs
out - most of the base network's failed episodes end in such a loop. In a deterministic world
where the observation shows everything that an action can change except what the action itself
just set (CraftWorld: a blocked move only turns the agent, and turning twice the same way does
nothing), repeating an action that left the observation unchanged is certain to do nothing
again. So that action is masked out of the next decision, until the observation changes. The
policy gradient uses the same masked distribution (``RolloutBuffer.base_masks``).

With ``back`` (an env's move-back table, ``api.reverse_moves()``; ``mask_backtrack``) a move that
did change the observation masks the move straight back for the next decision: the commonest
loop left, two cells visited in turn. In CraftWorld a shortest path never steps straight back
(facing any way at a cell takes at most one bump), so no optimal behaviour is lost, and a bump
after it (a dead end) changes nothing, so the way back opens again one decision later.
"""

from __future__ import annotations

import numpy as np


class RepeatedNoop:
    """Per env: the base network's last primitive action if it left the observation unchanged
    (with ``noop``) and, with ``back``, the move back after a move that changed it."""

    def __init__(
        self,
        n_envs: int,
        n_actions: int,
        *,
        noop: bool = True,
        back: np.ndarray | None = None,
    ) -> None:
        self.n_actions = int(n_actions)
        self.noop = bool(noop)
        self.back = None if back is None else np.asarray(back, dtype=np.int64)
        """``back[a]``: the move that undoes action ``a`` (-1: none)."""
        if self.back is not None and self.back.shape != (self.n_actions,):
            raise ValueError(f"a move-back table has {self.n_actions} entries")
        # indexed by actions, -1 (an option ran) included: a last entry -1 serves it
        self._undo = None if back is None else np.append(self.back, -1)
        self.last = np.full(int(n_envs), -1, dtype=np.int64)
        """The action to mask in each env (-1: none)."""

    def masks(self) -> np.ndarray:
        """``[N, A]`` bool, True where the action may be played."""
        m = np.ones((len(self.last), self.n_actions), dtype=bool)
        rows = np.flatnonzero(self.last >= 0)
        m[rows, self.last[rows]] = False
        return m

    def update(
        self,
        actions: np.ndarray,
        before: np.ndarray,
        after: np.ndarray,
        ended: np.ndarray,
    ) -> None:
        """After one decision per env: ``actions`` the base's primitive action (-1 where an
        option ran), the observations ``before`` and ``after`` it, ``ended`` where the episode
        ended (the next observation is a new episode's)."""
        a = np.asarray(actions, dtype=np.int64)
        same = (np.asarray(before) == np.asarray(after)).all(axis=-1)
        live = (a >= 0) & ~np.asarray(ended, dtype=bool)
        last = np.where(live & same, a, -1) if self.noop else np.full(len(a), -1)
        if self._undo is not None:
            last = np.where(live & ~same, self._undo[a], last)
        self.last = last


def mask_probs(p: np.ndarray, blocked: int) -> np.ndarray:
    """``p`` with action ``blocked`` removed and renormalised (unchanged if nothing is left)."""
    if blocked < 0:
        return p
    q = p.copy()
    q[blocked] = 0.0
    total = q.sum()
    return q / total if total > 0 else p
