"""``CraftWorldSMDPVector``: the SMDP layer (:mod:`optlib.envs.smdp`) over many CraftWorld worlds.

World ``i`` behaves exactly as ``SMDPEnv(CraftWorldEnv(task), options, mode="teleport")``
reset with seed ``seeds[i]``, then without a seed after each episode: the same observations,
option masks, rewards, durations and worlds, decision by decision (tested). Its worlds are a
:class:`~optlib.envs.craftworld.vector.CraftWorldVectorEnv`'s arrays, and a decision is
numpy over the worlds, grouped by what they chose:

* **the base network's primitive actions**: one masked primitive step of those worlds;
* **an option**: every world that chose it walks its shortest path together, one primitive
  step of all of them at a time, each leaving the walk when its option ends or its episode does
  (decisions of different durations, per world). The step each takes is the greedy descent of
  the option's distance field (:class:`~optlib.envs.craftworld.options.Field`), read from
  numpy arrays, ties broken by the lowest action as the single env breaks them;
* **an option that cannot start**: one waiting step, as :meth:`CraftWorldEnv.wait`.

Why the distance fields are one Python int for every world: a field is a breadth-first search
over a 12 x 12 grid, and the worlds' grids laid end to end (bit ``w * 144 + cell``) are searched
by the same shifts at once, since every world's boundary ring stops a shift from leaking into
its neighbour. One search serves the B worlds, and a field is kept until some world's grid
changes (``CraftWorldVectorEnv.version``: a cell emptied or a reset).

Only pre-encoded options resolve here (:func:`supports`), in teleport mode or in primitive mode
without traces (the same runs); a learnt option (whose one generator draws world after world,
and whose network on a batch of rows is not the bits of one row: ``experiments/neural_batch.py``),
or primitive mode's per-step traces for the off-policy learner, stay on single envs.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from optlib.core.errors import InvalidInputError
from optlib.envs.craftworld.options import UNREACHABLE, CraftOption, Field
from optlib.envs.craftworld.vector import CraftWorldVectorEnv
from optlib.envs.craftworld.world import (
    CELL_STEP,
    N_ACTIONS,
    SIZE,
    USE,
    World,
    _grow,
    bitmask,
    flood,
)
from optlib.envs.options import Option
from optlib.envs.starts import rng_start

_CELLS = SIZE * SIZE
_STEP = np.array(CELL_STEP, dtype=np.int64)
_NO_LAYER = np.int64(UNREACHABLE)


def supports(
    options: Sequence[Option], mode: str, traces: bool = False, max_steps: int = 100
) -> bool:
    """Whether these options resolve in batch: pre-encoded ones that may run a whole episode of
    ``max_steps`` (a walk is cut by the clock only), in teleport mode, or in primitive mode
    where nobody reads the per-step traces (a pre-encoded option's primitive run is its
    teleport's trajectory, reward and world: ``CraftWorldEnv.teleport``)."""
    if mode not in ("teleport", "primitive") or (mode == "primitive" and traces):
        return False
    return all(isinstance(o, CraftOption) and o.max_steps >= max_steps for o in options)


SCALAR_BELOW = 8
"""Fewer walking worlds than this walk one at a time: numpy's cost per call makes the jump
tables (:class:`_Descent`) dearer than a few Python walks over cached bit-set fields."""

_LIFT = 7
"""Jump tables of 1, 2, 4, ... 64 steps: any walk of up to 127 steps in 7 lookups."""


class _Grid:
    """A world's grid as :meth:`CraftOption.field` reads one (``grid``, ``grid_key``)."""

    __slots__ = ("grid",)

    def __init__(self, grid: np.ndarray) -> None:
        self.grid = grid

    def grid_key(self) -> bytes:
        return self.grid.tobytes()


def _unpack(bits: Sequence[int], n: int) -> np.ndarray:
    """Cell sets over ``n`` worlds (Python ints) as bools by ``w * 144 + cell``,
    ``[len(bits), n * 144]``."""
    size = n * _CELLS // 8
    raw = np.frombuffer(b"".join(x.to_bytes(size, "little") for x in bits), dtype=np.uint8)
    return np.unpackbits(raw, bitorder="little").view(bool).reshape(len(bits), n * _CELLS)


class _Descent:
    """A :class:`Field` over ``m`` worlds as jump tables by cell ``j * 144 + cell``.

    Off a target's face, :meth:`Field.descend`'s move does not depend on the facing (the steps
    to the USE are ``1 + walk`` away from a target and 1 beside one), so the walk is a chain of
    cells: ``jump[b][c]`` is the cell ``2**b`` moves on from ``c`` and ``face[b][c]`` the
    facing after them; ``steps[c]`` is the moves to a target's face from ``c`` (a state
    already facing one USEs at once)."""

    __slots__ = ("steps", "jump", "face", "beside", "targets")

    def __init__(self, field: Field, free: np.ndarray, m: int) -> None:
        sets = _unpack([field.beside, field.targets, *field.layers], m)
        beside, targets, layers = sets[0], sets[1], sets[2:]
        dist = np.full(m * _CELLS, _NO_LAYER, dtype=np.int64)
        if len(layers):  # layers are disjoint: a cell's walking distance is the one holding it
            dist = np.where(layers.any(axis=0), layers.argmax(axis=0), _NO_LAYER)
        cells = np.flatnonzero(free & (dist < _NO_LAYER))  # where a target is reached from
        h = np.where(beside[cells], 1, 1 + dist[cells])
        steps = np.full(m * _CELLS, _NO_LAYER, dtype=np.int64)
        steps[cells] = h
        nxt = np.arange(m * _CELLS, dtype=np.int64)
        act = np.zeros(m * _CELLS, dtype=np.int64)
        open_ = np.ones(len(cells), dtype=bool)
        for a in range(4):  # the lowest move that lowers the steps, as Field.descend
            n = cells + _STEP[a]
            to = np.where(free[n], n, cells)  # a move into a blocked cell only turns
            step = np.where(targets[to + _STEP[a]], 0, 1)
            ok = np.where(beside[to], step == h - 1, (h >= 2) & (dist[to] == h - 2)) & open_
            nxt[cells[ok]], act[cells[ok]] = to[ok], a
            open_ &= ~ok
        if open_.any():
            raise RuntimeError("descend found no move down from a reached state")
        self.jump = np.empty((_LIFT, m * _CELLS), dtype=np.int64)
        self.face = np.empty((_LIFT, m * _CELLS), dtype=np.int64)
        self.jump[0], self.face[0] = nxt, act
        for b in range(1, _LIFT):
            self.face[b] = self.face[b - 1][self.jump[b - 1]]
            self.jump[b] = self.jump[b - 1][self.jump[b - 1]]
        self.steps, self.beside, self.targets = steps, beside, targets

    def walk(
        self, c: np.ndarray, facing: np.ndarray, budget: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """From cells ``c`` facing ``facing``, at most ``budget`` moves towards the USE: (the
        moves to the target's face, the cell and facing reached, the moves made)."""
        h = np.where(self.beside[c] & self.targets[c + _STEP[facing]], 0, self.steps[c])
        moves = np.minimum(h, budget)
        for b in range(_LIFT):
            bit = (moves >> b) & 1 == 1
            if bit.any():
                facing = np.where(bit, self.face[b][c], facing)
                c = np.where(bit, self.jump[b][c], c)
        return h, c, facing, moves


class CraftWorldSMDPVector:
    """``num_envs`` CraftWorld worlds of one task under the SMDP layer (see the module).

    Actions: ``0..K-1`` run option ``k``; with the base slot, ``K + a`` plays primitive ``a``.
    """

    def __init__(
        self,
        num_envs: int,
        task: str,
        options: Sequence[Option],
        *,
        base: bool = True,
        max_steps: int = 100,
        gamma: float = 0.99,
        reward: str = "thesis",
        cookbook: str | None = None,
    ) -> None:
        if not supports(options, "teleport", max_steps=max_steps):
            raise InvalidInputError(
                "the batched SMDP layer takes pre-encoded CraftWorld options that may run the "
                f"whole episode ({max_steps} steps)"
            )
        self.vec = CraftWorldVectorEnv(
            num_envs, task, max_steps=max_steps, gamma=gamma, reward=reward, cookbook=cookbook
        )
        self.num_envs = num_envs
        self.options: list[CraftOption] = list(options)  # type: ignore[arg-type]
        self.n_options = len(self.options)
        self.n_primitive = N_ACTIONS
        self.base = base
        self.gamma = float(gamma)
        self.max_steps = max_steps
        self._powers = np.array([self.gamma**i for i in range(max_steps + 2)])
        """``gamma**i`` as Python computes it (the single env's discounts, bit for bit)."""
        K = self.n_options
        self._code = np.array([o.code for o in self.options], dtype=np.int64)
        self._wall = np.array([-1 if o.wall is None else o.wall for o in self.options])
        self._tool = np.array([-1 if o.tool is None else o.tool for o in self.options])
        self._kind = np.array([o.kind for o in self.options], dtype=np.int64)
        self._reach = np.zeros((2, num_envs, K, _CELLS), dtype=bool)
        """``[leg, world, option, cell]``: whether the leg's target can be faced from the cell
        (:meth:`Field.reaches`; leg 0 to the option's target, 1 to its pocket's wall), kept
        per world until its grid changes: ``_reach_version``."""
        self._reach_version = np.full((2, num_envs, K), -1, dtype=np.int64)
        self.scalar_below = SCALAR_BELOW
        """Walks of fewer worlds than this go one world at a time (:meth:`_walk_each`)."""
        self._seeds: list[int | None] = [None] * num_envs
        book = self.vec.book
        self._useful_kind = np.array(
            [-1 if o.kind in book.at_workshop else o.kind for o in self.options], dtype=np.int64
        )

    # -- episodes ----------------------------------------------------------------------------
    def reset(self, seeds: Sequence[int]) -> np.ndarray:
        """Every world's first episode, world ``i`` from seed ``seeds[i]``; observations."""
        self._seeds = [int(s) for s in seeds]
        obs, _ = self.vec.reset(seed=self._seeds)
        return obs

    def start(self, i: int) -> dict[str, Any]:
        """Where world ``i``'s next unseeded episode will begin (``envs.starts``)."""
        return rng_start(self.vec._rngs[i])

    def reset_worlds(self, idx: np.ndarray) -> np.ndarray:
        """New episodes in worlds ``idx`` from their own generators; their observations."""
        self.vec._reset_worlds(idx)
        return self.vec._observe(idx)

    def relocate(self, idx: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """``CraftWorldEnv.relocate_agent`` for worlds ``idx`` (ascending: ``rng`` draws in
        that order); their observations."""
        vec = self.vec
        at = np.zeros((len(idx), _CELLS), dtype=bool)
        at[np.arange(len(idx)), vec.y[idx] * SIZE + vec.x[idx]] = True
        reach = flood(bitmask(vec.grid[idx].reshape(-1) == 0), bitmask(at.reshape(-1)))
        cells = _unpack([reach], len(idx)).reshape(len(idx), _CELLS)
        counts = cells.sum(axis=1)
        for row, (w, count) in enumerate(zip(idx.tolist(), counts.tolist(), strict=True)):
            cell = int(np.flatnonzero(cells[row])[int(rng.integers(count))])
            vec.y[w], vec.x[w] = divmod(cell, SIZE)
        return vec._observe(idx)

    # -- masks -------------------------------------------------------------------------------
    def option_masks(self) -> np.ndarray:
        """``available`` of every option in every world ``[N, K]`` (``SMDPEnv.option_mask``):
        useful with the inventory (``CraftOption.useful``) and able to start."""
        vec = self.vec
        useful = np.empty((self.num_envs, self.n_options), dtype=bool)
        for k, option in enumerate(self.options):
            kind = self._useful_kind[k]
            useful[:, k] = vec.inv[:, kind] == 0 if kind >= 0 else self._can_craft(option.kind)
        w, k = np.nonzero(useful)
        out = np.zeros_like(useful)
        out[w, k] = self._legs(w, k) >= 0
        return out

    def _can_craft(self, workshop: int) -> np.ndarray:
        vec = self.vec
        rules = vec._r_ws == workshop
        held = vec.inv[:, None, :] >= vec._r_req[None, rules, :]
        return held.all(axis=-1).any(axis=1)

    def _field(self, w: np.ndarray, k: np.ndarray, gate: np.ndarray) -> tuple[Field, np.ndarray]:
        """One :class:`Field` over rows ``(world w, option k, leg gate)`` laid end to end
        (row j's grid is world ``w[j]``'s; its targets option ``k[j]``'s cells, or for leg 1
        the pocket's wall cells next to them), and the rows' free cells."""
        flat = self.vec.grid[w].reshape(len(w), _CELLS)
        cells = flat == self._code[k][:, None]
        targets = bitmask((cells & ~gate[:, None]).reshape(-1))
        if gate.any():  # wall cells next to a target cell (the pocket's wall)
            walls = bitmask(((flat == self._wall[k][:, None]) & gate[:, None]).reshape(-1))
            targets |= walls & _grow(bitmask((cells & gate[:, None]).reshape(-1)))
        free = flat.reshape(-1) == 0
        return Field(bitmask(free), targets), free

    def _reaches(self, w: np.ndarray, k: np.ndarray, gate: int) -> np.ndarray:
        """Whether leg ``gate`` of option ``k[j]`` reaches its target from world ``w[j]``'s
        agent, from the cache (rebuilt, in one search, for the pairs whose grid changed)."""
        vec = self.vec
        stale = self._reach_version[gate, w, k] != vec.version[w]
        if stale.any():
            sw, sk = w[stale], k[stale]
            pairs = np.unique(sw * self.n_options + sk)  # a world may ask twice for an option
            sw, sk = np.divmod(pairs, self.n_options)
            field, _ = self._field(sw, sk, np.full(len(sw), bool(gate)))
            self._reach[gate, sw, sk] = _unpack([field.reach], len(sw)).reshape(len(sw), _CELLS)
            self._reach_version[gate, sw, sk] = vec.version[sw]
        return self._reach[gate, w, k, vec.y[w] * SIZE + vec.x[w]]

    def _legs(self, w: np.ndarray, k: np.ndarray) -> np.ndarray:
        """``CraftOption.leg`` of option ``k[j]`` in world ``w[j]``: 0 straight to the target,
        1 to its pocket's wall, -1 neither reachable (``can_start`` is ``leg >= 0``)."""
        leg = np.where(self._reaches(w, k, 0), 0, -1)
        gated = (leg < 0) & (self._wall[k] >= 0)
        if gated.any():
            gated[gated] = self.vec.inv[w[gated], self._tool[k[gated]]] > 0
            if gated.any():
                g = np.flatnonzero(gated)
                leg[g[self._reaches(w[g], k[g], 1)]] = 1
        return leg

    # -- a decision --------------------------------------------------------------------------
    def step(self, actions: np.ndarray, active: np.ndarray) -> dict[str, np.ndarray]:
        """One decision of the ``active`` worlds: each plays ``actions[i]`` to its end.

        Returns arrays over the worlds (inactive rows: zeros, ``obs`` unchanged): ``obs`` (after
        the decision, before any reset), ``reward`` (discounted over the decision's own
        length), ``env_reward`` (undiscounted), ``discount`` (``gamma**duration``),
        ``duration``, ``terminated``, ``truncated``, ``goal_reached`` (the env's own info)."""
        n = self.num_envs
        actions = np.asarray(actions, dtype=np.int64)
        if actions.shape != (n,):
            raise InvalidInputError(f"actions must be {n} integers, got shape {actions.shape}")
        span = self.n_options + (self.n_primitive if self.base else 0)
        if ((actions < 0) | (actions >= span))[active].any():
            bad = int(actions[active & ((actions < 0) | (actions >= span))][0])
            raise InvalidInputError(f"SMDP action {bad} out of range [0, {span})")
        out = {
            "reward": np.zeros(n, dtype=np.float64),
            "env_reward": np.zeros(n, dtype=np.float64),
            "duration": np.zeros(n, dtype=np.int64),
            "terminated": np.zeros(n, dtype=bool),
            "truncated": np.zeros(n, dtype=bool),
        }
        K = self.n_options
        prim = np.flatnonzero(active & (actions >= K))
        if len(prim):
            self._primitive(prim, actions[prim] - K, out)
        if len(prim) < n:
            e = np.flatnonzero(active & (actions < K))
            if len(e):
                self._run_options(e, actions[e], out)
        out["discount"] = np.where(active, self._powers[out["duration"]], 1.0)
        out["goal_reached"] = self.vec.inv[:, self.vec.spec_task.goal] > 0  # as the env's info
        out["obs"] = self.vec._observe()
        return out

    def _score(self, e: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The single env's ``_score`` for worlds ``e`` with step rewards ``r``: (terminated,
        truncated, reward with the goal's)."""
        vec = self.vec
        te = vec.inv[e, vec.spec_task.goal] > 0
        tr = ~te & (vec.t[e] >= self.max_steps)
        if te.any():
            r = r + np.where(te, vec._goal_reward[vec.t[e]], 0.0)
        return te, tr, r

    def _primitive(self, e: np.ndarray, a: np.ndarray, out: dict[str, np.ndarray]) -> None:
        rew = np.zeros(self.num_envs)
        self.vec.apply_actions(e, a, rew)
        self._one_step(e, rew[e], out)

    def _wait(self, e: np.ndarray, out: dict[str, np.ndarray]) -> None:
        vec = self.vec
        vec.t[e] += 1
        vec.used_on[e] = vec.picked[e] = -1
        self._one_step(e, np.zeros(len(e)), out)

    def _one_step(self, e: np.ndarray, r: np.ndarray, out: dict[str, np.ndarray]) -> None:
        """A one-step decision's row of ``out`` for worlds ``e`` with step rewards ``r``."""
        te, tr, r = self._score(e, r)
        out["reward"][e] = out["env_reward"][e] = r
        out["duration"][e] = 1
        out["terminated"][e], out["truncated"][e] = te, tr

    def _run_options(self, e: np.ndarray, k: np.ndarray, out: dict[str, np.ndarray]) -> None:
        """``CraftWorldEnv.teleport`` of option ``k[j]`` in world ``e[j]``, every world at
        once, leg by leg: one search gives each walking world's field, each jumps along its
        descent to the USE (:class:`_Descent`), cut where its clock runs out; then the USEs; a
        USE that opened a pocket starts that world's next leg."""
        vec = self.vec
        leg = self._legs(e, k)
        if (leg < 0).any():
            self._wait(e[leg < 0], out)
        walking, k, leg = e[leg >= 0], k[leg >= 0], leg[leg >= 0]
        started = walking
        total = np.zeros(self.num_envs)
        disc = np.zeros(self.num_envs)
        rew = np.zeros(self.num_envs)
        steps = out["duration"]  # the option's steps so far, by world
        while len(walking):
            left = self.max_steps - vec.t[walking]
            if len(walking) < self.scalar_below:
                h, cell, facing, moves = self._walk_each(walking, k, leg, left)
            else:
                rows = np.arange(len(walking))
                descent = _Descent(*self._field(walking, k, leg == 1), len(walking))
                c = rows * _CELLS + vec.y[walking] * SIZE + vec.x[walking]
                h, c, facing, moves = descent.walk(c, vec.facing[walking], left)
                cell = c - rows * _CELLS
            vec.y[walking], vec.x[walking] = np.divmod(cell, SIZE)
            vec.facing[walking] = facing
            moved = walking[moves > 0]
            vec.used_on[moved] = vec.picked[moved] = -1
            vec.t[walking] += moves
            steps[walking] += moves
            cut = h >= left  # the clock ran out on the way: truncated, no USE
            out["truncated"][walking[cut]] = True
            using, k = walking[~cut], k[~cut]
            if not len(using):
                break
            rew[using] = 0.0
            vec.apply_actions(using, np.full(len(using), USE, dtype=np.int64), rew)
            te, tr, r = self._score(using, rew[using])
            total[using] += r
            disc[using] += self._powers[steps[using]] * r
            steps[using] += 1
            out["terminated"][using], out["truncated"][using] = te, tr
            go_on = ~(te | tr | (vec.used_on[using] == self._kind[k]))
            walking, k = using[go_on], k[go_on]  # a USE that opened the pocket: its next leg
            leg = self._legs(walking, k)
            walking, k, leg = walking[leg >= 0], k[leg >= 0], leg[leg >= 0]
        out["reward"][started] = disc[started]
        out["env_reward"][started] = total[started]

    def _walk_each(
        self, walking: np.ndarray, k: np.ndarray, leg: np.ndarray, left: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`_Descent.walk` for a few worlds, one at a time: each world's field from its
        option's own cache (bit sets keyed by the grid, as the single env reads them) and its
        descent step by step. Below ``scalar_below`` walkers this is the cheaper of the two;
        both walk the same path (tested)."""
        vec = self.vec
        m = len(walking)
        h, cell, facing, moves = (np.empty(m, dtype=np.int64) for _ in range(4))
        at = zip(walking.tolist(), k.tolist(), leg.tolist(), left.tolist(), strict=True)
        for j, (w, option, gate, budget) in enumerate(at):
            field = self.options[option].field(_Grid(vec.grid[w]), bool(gate))
            c, f = int(vec.y[w]) * SIZE + int(vec.x[w]), int(vec.facing[w])
            here = field.at(c, f)
            n = min(here, budget)
            for _ in range(n):
                a = field.descend(c, f)
                step = c + CELL_STEP[a]
                c, f = (step if (field.free >> step) & 1 else c), a
            h[j], cell[j], facing[j], moves[j] = here, c, f, n
        return h, cell, facing, moves

    # -- checkpoints -------------------------------------------------------------------------
    def state_dict(self, i: int) -> dict[str, Any]:
        """World ``i``'s episode in ``CraftWorldEnv.state_dict``'s form (either env loads it)."""
        vec = self.vec
        return {
            "family": "craftworld",
            "task": vec.task,
            "rng": dict(vec._rngs[i].bit_generator.state),
            "rng_seed": self._seeds[i],
            "done": False,
            "world": {
                "grid": vec.grid[i].copy(),
                "y": int(vec.y[i]),
                "x": int(vec.x[i]),
                "facing": int(vec.facing[i]),
                "inv": vec.inv[i].copy(),
                "t": int(vec.t[i]),
                "used_on": int(vec.used_on[i]),
                "picked": int(vec.picked[i]),
                "obs": vec._observe(np.array([i]))[0],
            },
        }

    def load_state_dict(self, i: int, state: dict[str, Any]) -> np.ndarray:
        """Continue world ``i`` from a ``state_dict`` (this layer's or a single env's)."""
        vec = self.vec
        ws = state.get("world")
        if state.get("family") != "craftworld" or state.get("task") != vec.task or ws is None:
            raise InvalidInputError(
                f"a {state.get('family')} state of task {state.get('task')!r} cannot restore "
                f"world {i} of a CraftWorld task {vec.task!r}"
            )
        if state.get("done"):
            raise InvalidInputError("a training checkpoint's worlds are never between episodes")
        grid = np.array(ws["grid"], dtype=np.uint8)
        if grid.shape != (SIZE, SIZE):
            raise InvalidInputError(f"a CraftWorld grid is {SIZE}x{SIZE}, not {grid.shape}")
        vec._rngs[i].bit_generator.state = state["rng"]
        self._seeds[i] = state.get("rng_seed")
        vec.grid[i] = grid
        vec.y[i], vec.x[i], vec.facing[i] = int(ws["y"]), int(ws["x"]), int(ws["facing"])
        vec.t[i], vec.used_on[i], vec.picked[i] = (
            int(ws["t"]),
            int(ws["used_on"]),
            int(ws["picked"]),
        )
        vec.inv[i] = np.asarray(ws["inv"])
        vec.version[i] += 1
        idx = np.array([i])
        vec._table.load(idx, grid[None])
        vec._table.set_held(idx, vec.inv[idx])
        vec._done[i] = False
        return vec._observe(idx)[0]

    def world(self, i: int) -> World:
        """A copy of world ``i`` as a single env's :class:`World`."""
        return self.vec.world(i)
