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

With ``offsets`` (an env's move table, ``api.move_offsets()``) and ``revisit = k`` the rule looks
further back: during a run of base decisions, a move into one of the last ``k`` cells the agent
stood on is masked (the cells are tracked relative to where the run began, from the moves that
changed the observation). A shortest path never enters a cell twice (re-facing at a cell takes
one bump, a way back and forth at least two steps), so the rule removes only detours: the cycles
round an obstacle that a memoryless policy follows until chance breaks them. Where every move
is ruled out (by the trail, or by a bump earlier in the run: a dead end), the trail rule is
lifted until the agent enters a cell it has not stood on.

With ``tried`` (and ``offsets``, which say which actions are moves) the first rule remembers
more than the last action: every move that left the observation unchanged since it last changed
stays masked. Two blocked moves in turn (into a workshop, then into a rock) each turn the agent,
so the last-action rule alone lets it alternate them for the rest of an episode, the policy
seeing one observation throughout. A blocked move turns the agent, so what an action that is
not a move does (USE) may change with it: such an action stays masked only until the next
move. The rule costs a way back to a facing already tried (the agent must leave the cell and
return), and it is lifted where it would leave nothing to play.
"""

from __future__ import annotations

from typing import Any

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
        offsets: np.ndarray | None = None,
        revisit: int = 0,
        tried: bool = False,
    ) -> None:
        self.n_actions = int(n_actions)
        self.noop = bool(noop)
        self.tried_rule = bool(tried)
        """Whether the rules include ``tried`` (what :meth:`fresh` copies)."""
        self.tried_on = self.tried_rule
        """Whether ``tried`` applies now: a trainer holds it off early in a run
        (``masks.tried_after``)."""
        self.tried = np.zeros((int(n_envs), self.n_actions), dtype=bool)
        """Per env (``tried``): the actions that left the observation unchanged since it last
        changed."""
        self.back = None if back is None else np.asarray(back, dtype=np.int64)
        """``back[a]``: the move that undoes action ``a`` (-1: none)."""
        if self.back is not None and self.back.shape != (self.n_actions,):
            raise ValueError(f"a move-back table has {self.n_actions} entries")
        # indexed by actions, -1 (an option ran) included: a last entry -1 serves it
        self._undo = None if back is None else np.append(self.back, -1)
        self.last = np.full(int(n_envs), -1, dtype=np.int64)
        """The action to mask in each env (-1: none)."""
        self.revisit = int(revisit)
        self.offsets = None if offsets is None else np.asarray(offsets, dtype=np.int64)
        """``offsets[a]``: the cell move ``a`` steps to, ``(dy, dx)`` ((0, 0): not a move)."""
        if (self.revisit or self.tried_rule) and (
            self.offsets is None or self.offsets.shape != (self.n_actions, 2)
        ):
            raise ValueError(
                f"the revisit and tried rules need a move table of {self.n_actions} x 2"
            )
        self._moves = (
            []
            if self.offsets is None
            else [(a, int(dy), int(dx)) for a, (dy, dx) in enumerate(self.offsets) if dy or dx]
        )  # (action, dy, dx) of each move
        self._is_move = np.zeros(self.n_actions, dtype=bool)
        self._is_move[[m[0] for m in self._moves]] = True
        n = int(n_envs)
        self.trail: list[list[tuple[int, int]]] = [[(0, 0)] for _ in range(n)]
        """Per env, the cells of the current run of base decisions, in order (relative)."""
        self.bumped: list[set[tuple[int, int]]] = [set() for _ in range(n)]
        """Per env, cells a move of this run bumped into (relative)."""
        self.lifted = np.zeros(n, dtype=bool)
        """Where the trail rule is off until the agent enters a new cell (a dead end)."""

    def fresh(self, n_envs: int) -> RepeatedNoop:
        """The same rules for ``n_envs`` other envs, with no memory yet (evaluation, replays)."""
        return RepeatedNoop(
            n_envs,
            self.n_actions,
            noop=self.noop,
            back=self.back,
            offsets=self.offsets,
            revisit=self.revisit,
            tried=self.tried_rule,
        )

    def state_dict(self) -> dict[str, Any]:
        """The rules' memory as plain data (``adaptation.checkpoint``)."""
        return {
            "last": self.last,
            "trail": [list(t) for t in self.trail],
            "bumped": [sorted(b) for b in self.bumped],
            "lifted": self.lifted,
            "tried": self.tried,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Put :meth:`state_dict` back (a checkpoint of an older optlib has ``last`` only)."""
        self.last = np.asarray(state["last"], dtype=np.int64)
        if "trail" in state:
            self.trail = [[tuple(c) for c in t] for t in state["trail"]]
            self.bumped = [{tuple(c) for c in b} for b in state["bumped"]]
            self.lifted = np.asarray(state["lifted"], dtype=bool)
        if "tried" in state:
            self.tried = np.asarray(state["tried"], dtype=bool).reshape(self.tried.shape)

    def masks(self) -> np.ndarray:
        """``[N, A]`` bool, True where the action may be played."""
        m = np.ones((len(self.last), self.n_actions), dtype=bool)
        rows = np.flatnonzero(self.last >= 0)
        m[rows, self.last[rows]] = False
        if self.tried_on:
            left = m & ~self.tried
            keep = left.any(axis=1)  # never mask every action
            m[keep] = left[keep]
        if self.revisit:
            self._mask_trail(m)
        return m

    def _mask_trail(self, m: np.ndarray) -> None:
        for i, trail in enumerate(self.trail):
            if self.lifted[i] or len(trail) < 2:
                continue
            y, x = trail[-1]
            recent = set(trail[-self.revisit - 1 : -1])
            ahead = [(a, (y + dy, x + dx)) for a, dy, dx in self._moves]
            known = recent | self.bumped[i]
            if all(c in known for _, c in ahead):  # a dead end: lift until a new cell
                self.lifted[i] = True
                continue
            for a, c in ahead:
                if c in recent:
                    m[i, a] = False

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
        if self.tried_on:
            self.tried[~(live & same)] = False
            rows = np.flatnonzero(live & same)
            self.tried[rows, a[rows]] = True
            turned = rows[self._is_move[a[rows]]]  # a blocked move turned the agent
            self.tried[np.ix_(turned, ~self._is_move)] = False
        if self.revisit:
            self._follow(a, same, live)

    def _follow(self, a: np.ndarray, same: np.ndarray, live: np.ndarray) -> None:
        for i in range(len(a)):
            if not live[i]:  # an option ran or the episode ended: a new run begins
                self.trail[i], self.bumped[i], self.lifted[i] = [(0, 0)], set(), False
                continue
            dy, dx = (int(v) for v in self.offsets[a[i]])
            if dy == 0 and dx == 0:  # not a move (USE)
                continue
            y, x = self.trail[i][-1]
            cell = (y + dy, x + dx)
            if same[i]:
                self.bumped[i].add(cell)
                continue
            if self.lifted[i] and cell not in self.trail[i]:
                self.lifted[i] = False
            self.trail[i].append(cell)


def mask_probs(p: np.ndarray, blocked: int) -> np.ndarray:
    """``p`` with action ``blocked`` removed and renormalised (unchanged if nothing is left)."""
    if blocked < 0:
        return p
    q = p.copy()
    q[blocked] = 0.0
    total = q.sum()
    return q / total if total > 0 else p


def option_rules(config: dict[str, Any]) -> dict[str, Any]:
    """The ``NeuralOption`` arguments that keep the rules a stored run's base network trained
    with (``mask_repeated_noop``, ``back_moves``, ``move_offsets``, ``revisit``, ``mask_tried``):
    an option annexed from it masks what the network learnt under."""
    from optlib.adaptation.config import stored_field
    from optlib.envs.catalog import move_offsets, reverse_moves

    env = str(config.get("env", "craftworld"))
    revisit = int(stored_field(config, "masks.revisit", 0) or 0)
    tried = bool(stored_field(config, "masks.tried", False))
    return {
        "mask_repeated_noop": bool(stored_field(config, "masks.repeated_noop", False)),
        "back_moves": (
            [int(b) for b in reverse_moves(env)]
            if stored_field(config, "masks.backtrack")
            else None
        ),
        "move_offsets": move_offsets(env).tolist() if revisit or tried else None,
        "revisit": revisit,
        "mask_tried": tried,
    }
