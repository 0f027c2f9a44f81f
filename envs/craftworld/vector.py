"""``CraftWorldVectorEnv``: many CraftWorld worlds stepped together in numpy.

Sub-env ``i`` behaves exactly as a :class:`~optlib.envs.craftworld.env.CraftWorldEnv` reset
with seed ``seed + i`` (then reset without a seed after each episode): the same generator, the
same rules, the same observation (tested). Observations are built for all worlds in one
vectorised pass from per-world caches that are updated only where a cell empties.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils.seeding import np_random
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from optlib.core.errors import InvalidInputError
from optlib.envs.craftworld.cookbook import load_cookbook
from optlib.envs.craftworld.env import goal_rewards, render_rgb, render_text, resolve_task
from optlib.envs.craftworld.obs import ObsTable
from optlib.envs.craftworld.world import (
    DX,
    DY,
    N_ACTIONS,
    SIZE,
    USE,
    World,
    generate_batch,
    obs_dim,
    task_spec,
)

_NONE, _PRIMITIVE, _WORKSHOP, _OBSTACLE = range(4)
_DY = np.array(DY, dtype=np.int64)
_DX = np.array(DX, dtype=np.int64)
_CELLS = SIZE * SIZE


class CraftWorldVectorEnv(VectorEnv):
    """``num_envs`` CraftWorld worlds of one task, stepped as a batch (numpy, no per-world
    Python loop); world ``i`` reset with seed ``s`` behaves as ``CraftWorldEnv`` reset with it.

    ## Action Space
    ``MultiDiscrete([5] * num_envs)``: each world's ``CraftWorldEnv`` action (0 DOWN, 1 UP,
    2 LEFT, 3 RIGHT, 4 USE).

    ## Observation Space
    ``Box(0, 1, (num_envs, 2091), uint8)``: each world's ``CraftWorldEnv`` observation.

    ## Rewards
    Each world's ``CraftWorldEnv`` reward: +1 when the goal item enters the inventory, -0.3
    for each primitive picked up that the goal never needs.

    ## Starting State
    ``reset(seed=s)`` draws world ``i`` from seed ``s + i`` (or ``seed=[s_0, ...]``, one per
    world), as ``CraftWorldEnv.reset`` draws it.

    ## Episode End
    Per world: terminated when the goal item is in its inventory, truncated after
    ``max_steps`` primitive steps; then reset as the autoreset mode says.

    Autoreset mode ``NEXT_STEP`` (gymnasium's default): the step after an episode ends resets
    that world (its action is ignored, reward 0). ``autoreset_mode="same_step"`` resets at once:
    the last observation and info go to ``info["final_obs"]`` / ``info["final_info"]`` (masks
    ``info["_final_obs"]`` / ``info["_final_info"]``).
    ``info`` holds arrays over the worlds: ``goal_reached`` (bool), ``picked`` (kind index, -1
    for none) and ``t`` (primitive steps so far).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": ["ansi", "rgb_array"]}

    def __init__(
        self,
        num_envs: int = 1,
        task: str = "plank",
        *,
        max_steps: int = 100,
        gamma: float = 0.99,
        reward: str = "thesis",
        cookbook: str | Path | None = None,
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
    ) -> None:
        if not (isinstance(num_envs, int) and num_envs > 0):
            raise InvalidInputError(f"num_envs must be a positive integer, got {num_envs!r}")
        if not (isinstance(max_steps, int) and max_steps > 0):
            raise InvalidInputError(f"max_steps must be a positive integer, got {max_steps!r}")
        if not 0.0 < gamma <= 1.0:
            raise InvalidInputError(f"gamma must be in (0, 1], got {gamma!r}")
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            mode = {"next_step": AutoresetMode.NEXT_STEP, "same_step": AutoresetMode.SAME_STEP}.get(
                str(autoreset_mode).lower()
            )
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise InvalidInputError(
                f"unknown autoreset_mode {autoreset_mode!r} (next_step or same_step)"
            )
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise InvalidInputError(
                f"unknown render_mode {render_mode!r} (ansi, rgb_array or none)"
            )
        self.book = book = load_cookbook(cookbook)
        self.task = resolve_task(book, task)
        self.spec_task = spec = task_spec(book, self.task)
        self.num_envs = num_envs
        self.max_steps = max_steps
        self.gamma = float(gamma)
        self.reward = reward
        self._goal_reward = goal_rewards(reward, gamma, max_steps)
        self.render_mode = render_mode
        self.metadata = dict(self.metadata, autoreset_mode=mode)
        self.autoreset_mode = mode
        k = self.n_kinds = book.n_kinds
        self.single_observation_space = gym.spaces.Box(0, 1, (obs_dim(k),), dtype=np.uint8)
        self.single_action_space = gym.spaces.Discrete(N_ACTIONS)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)

        # what USE does to each cell code: nothing, pick up, craft, remove with a tool
        self._cls = np.zeros(k + 1, dtype=np.int8)
        self._tool = np.zeros(k + 1, dtype=np.int64)
        self._consumed = np.zeros(k + 1, dtype=np.int16)
        for p in book.primitives:
            self._cls[p + 1] = _PRIMITIVE
        for w in book.workshops:
            self._cls[w + 1] = _WORKSHOP
        for o, ob in book.obstacles.items():
            self._cls[o + 1] = _OBSTACLE
            self._tool[o + 1] = ob.tool
            self._consumed[o + 1] = int(ob.consumed)
        recipes = [r for w in book.workshops for r in book.at_workshop[w]]  # rule order
        self._r_ws = np.array([r.at for r in recipes], dtype=np.int64)
        self._r_item = np.array([r.item for r in recipes], dtype=np.int64)
        self._r_req = np.zeros((len(recipes), k), dtype=np.int16)
        for i, r in enumerate(recipes):
            for kind, n in r.use:
                self._r_req[i, kind] = n
        self._penalty = spec.penalty

        n = num_envs
        self.grid = np.zeros((n, SIZE, SIZE), dtype=np.uint8)
        self._table = ObsTable(n, k)  # every world's observation rows (see obs.py)
        self.y = np.zeros(n, dtype=np.int64)
        self.x = np.zeros(n, dtype=np.int64)
        self.facing = np.zeros(n, dtype=np.int64)
        self.inv = np.zeros((n, k), dtype=np.int16)
        self.t = np.zeros(n, dtype=np.int64)
        self.used_on = np.full(n, -1, dtype=np.int64)
        self.picked = np.full(n, -1, dtype=np.int64)
        self._done = np.zeros(n, dtype=bool)
        self.version = np.zeros(n, dtype=np.int64)
        """Each world's grid version: it counts the cells emptied and the resets (the SMDP
        layer's distance fields are kept until it changes)."""
        self._rngs: list[np.random.Generator] = []
        self._ar = np.arange(n)

    # -- resets ---------------------------------------------------------------------------------
    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise InvalidInputError(f"reset needs {n} seeds, got {len(seeds)}")
        self._rngs = [np_random(s)[0] for s in seeds]
        self._reset_worlds(self._ar)
        return self._observe(), self._info()

    def _reset_worlds(self, idx: np.ndarray) -> None:
        # in chunks: a thousand worlds at once (every world truncating together) would spill
        # the generator's and the table's working arrays out of cache
        for chunk in np.array_split(idx, -(-len(idx) // 64)):
            rngs = [self._rngs[e] for e in chunk.tolist()]
            grids, self.y[chunk], self.x[chunk] = generate_batch(self.book, self.spec_task, rngs)
            self.grid[chunk] = grids
            self._table.load(chunk, grids)
        self.version[idx] += 1
        self.facing[idx] = 0
        self.inv[idx] = 0
        self.t[idx] = 0
        self.used_on[idx] = -1
        self.picked[idx] = -1
        self._done[idx] = False

    # -- stepping -------------------------------------------------------------------------------
    def step(self, actions):
        if not self._rngs:
            raise InvalidInputError("CraftWorldVectorEnv.step called before reset()")
        a = np.asarray(actions)
        if a.shape != (self.num_envs,) or a.dtype.kind not in "iu":
            raise InvalidInputError(
                f"actions must be {self.num_envs} integers, got shape {a.shape} {a.dtype}"
            )
        a = a.astype(np.int64, copy=False)
        if (a.view(np.uint64) >= N_ACTIONS).any():  # negatives wrap round to huge values
            bad = a[(a < 0) | (a >= N_ACTIONS)][0]
            raise InvalidInputError(f"CraftWorld action {int(bad)} out of range [0, {N_ACTIONS})")
        n = self.num_envs
        reward = np.zeros(n, dtype=np.float64)
        restart = self._done.copy() if self.autoreset_mode == AutoresetMode.NEXT_STEP else None
        live: np.ndarray | None = None  # None: every world steps (the common case, kept cheap)
        if restart is not None and restart.any():
            self._reset_worlds(np.flatnonzero(restart))
            live = ~restart
        e = self._ar if live is None else np.flatnonzero(live)
        self.apply_actions(e, a if live is None else a[e], reward)

        terminated = self.inv[:, self.spec_task.goal] > 0
        truncated = self.t >= self.max_steps
        if live is not None:
            terminated &= live
            truncated &= live
        truncated &= ~terminated
        if terminated.any():
            reward[terminated] += self._goal_reward[self.t[terminated]]
        done = terminated | truncated
        self._done = done.copy()
        obs = self._observe()
        info = self._info()
        if self.autoreset_mode == AutoresetMode.SAME_STEP and done.any():
            # as gymnasium's SyncVectorEnv: the reset worlds' observation and info are the new
            # episode's; the ended episode's are under final_obs / final_info
            idx = np.flatnonzero(done)
            final = np.empty(n, dtype=object)
            for i in idx.tolist():
                final[i] = obs[i].copy()
            self._reset_worlds(idx)
            obs[idx] = self._observe(idx)
            final_info = info
            info = self._info()
            info["final_obs"], info["_final_obs"] = final, done.copy()
            info["final_info"], info["_final_info"] = final_info, done.copy()
        return obs, reward, terminated, truncated, info

    def apply_actions(self, e: np.ndarray, a: np.ndarray, reward: np.ndarray) -> None:
        """One primitive step of the worlds ``e`` (distinct indices) playing ``a`` (int64, one
        per world, already checked): the clock, moves and USE; each world's pick-up penalty is
        added to ``reward[world]``. Goal, truncation and resets are the caller's (``step``; the
        SMDP layer's option walks, ``smdp_vector``)."""
        if e is self._ar:  # every world (the flat agent's every step): no index needed
            self.used_on.fill(-1)
            self.picked.fill(-1)
            self.t += 1
        else:
            self.used_on[e] = -1
            self.picked[e] = -1
            self.t[e] += 1

        # moves: turn, and step if the cell ahead is empty
        grid = self.grid.reshape(-1)
        m = a < USE
        if m.any():
            ee, d = e[m], a[m]
            self.facing[ee] = d
            ny, nx = self.y[ee] + _DY[d], self.x[ee] + _DX[d]
            ok = grid.take(ee * _CELLS + ny * SIZE + nx) == 0
            self.y[ee[ok]], self.x[ee[ok]] = ny[ok], nx[ok]

        # USE on the faced cell
        e = e[a == USE]
        if len(e):
            f = self.facing[e]
            r, c = self.y[e] + _DY[f], self.x[e] + _DX[f]
            code = grid.take(e * _CELLS + r * SIZE + c).astype(np.int64)
            hit = code > 0
            e, r, c, code = e[hit], r[hit], c[hit], code[hit]
            self.used_on[e] = code - 1
            cls = self._cls[code]
            changed = []
            m = cls == _PRIMITIVE
            if m.any():
                ee, k = e[m], code[m] - 1
                self._clear(ee, r[m], c[m])
                self.inv[ee, k] += 1
                self.picked[ee] = k
                reward[ee] += self._penalty[k]
                changed.append(ee)
            m = cls == _OBSTACLE
            if m.any():
                ee, cc = e[m], code[m]
                tool = self._tool[cc]
                held = self.inv[ee, tool] > 0
                if held.any():
                    ee, tool, cc = ee[held], tool[held], cc[held]
                    self._clear(ee, r[m][held], c[m][held])
                    self.inv[ee, tool] -= self._consumed[cc]
                    changed.append(ee)
            m = cls == _WORKSHOP
            if m.any():
                changed.append(self._craft(e[m], code[m] - 1))
            if changed:
                ee = np.concatenate(changed)
                self._table.set_held(ee, self.inv[ee])

    def world(self, i: int) -> World:
        """A copy of world ``i`` as the single env's :class:`World` (for rendering, planning)."""
        if not self._rngs:
            raise InvalidInputError("CraftWorldVectorEnv.world called before reset()")
        w = World(self.book, self.spec_task, self.grid[i].copy(), int(self.y[i]), int(self.x[i]))
        w.facing, w.t = int(self.facing[i]), int(self.t[i])
        w.inv = self.inv[i].astype(w.inv.dtype)
        w._table.held[0] = w.inv > 0  # the observation's inventory rows, as World.apply keeps them
        w.obs = w.observe()
        return w

    def render(self) -> tuple[Any, ...] | None:
        """Each world's frame, as the single env renders it (gymnasium's vector convention)."""
        if self.render_mode is None:
            return None
        draw = render_text if self.render_mode == "ansi" else render_rgb
        return tuple(draw(self.world(i)) for i in range(self.num_envs))

    def _clear(self, e: np.ndarray, r: np.ndarray, c: np.ndarray) -> None:
        """Empty cells (e, r, c) and rebuild those worlds' observation caches."""
        self.grid[e, r, c] = 0
        self.version[e] += 1
        self._table.clear(e, r, c)

    def _craft(self, e: np.ndarray, ws: np.ndarray) -> np.ndarray:
        """The crafting rule for every world in ``e`` USEing workshop ``ws``; returns those
        that crafted something."""
        held = self.inv[e]
        ok = (self._r_ws[None, :] == ws[:, None]) & (
            held[:, None, :] >= self._r_req[None, :, :]
        ).all(axis=-1)
        any_ok = ok.any(axis=1)
        e, rule = e[any_ok], ok[any_ok].argmax(axis=1)
        self.inv[e] -= self._r_req[rule]
        self.inv[e, self._r_item[rule]] += 1
        return e

    # -- observations ---------------------------------------------------------------------------
    def _observe(self, idx: np.ndarray | None = None) -> np.ndarray:
        if idx is None:
            idx = self._ar
        return self._table.observe(idx, self.y[idx], self.x[idx])

    def _info(self) -> dict[str, Any]:
        return {
            "goal_reached": self.inv[:, self.spec_task.goal] > 0,
            "picked": self.picked.copy(),
            "t": self.t.copy(),
        }
