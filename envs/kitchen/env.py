"""``optlib/Kitchen-v0``: a symbolic iTHOR kitchen with the thesis's state and action spaces.

See docs/envs/kitchen.md for the action table, the observation columns, rewards and the tasks.
The env is raw (no ``TimeLimit``): it counts its own time limit of ``max_steps`` primitive
steps and implements the SMDP protocol of :mod:`optlib.envs.smdp` (``state``, ``teleport``,
``wait``, ``gamma``), plus ``relocate_agent`` and ``snapshot``/``restore``.

Why one module above 500 lines: one env class, :class:`KitchenEnv`, over one episode state (the
layout, the world, the pose, the clock, the goal, the observation cache): reset, step and the
SMDP protocol change it, snapshot / restore and state_dict / load_state_dict must name every
part of it, and the renderers read it.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from optlib.core.errors import InvalidInputError
from optlib.envs.kitchen.generation import build_layout
from optlib.envs.kitchen.layout import (
    _YAW_DIR,
    BLOCK,
    COUNTER,
    FLOOR,
    GRID,
    HORIZONS,
    MICRO,
    N_HZ,
    N_YAW,
    POSES_PER_CELL,
    STOVE,
    TABLE,
    TOASTER,
    Layout,
)
from optlib.envs.kitchen.options import DONE, FAIL, NAV, KitchenOption, make_option
from optlib.envs.kitchen.spec import (
    FIXTURE_MASK,
    N_ACTIONS,
    N_ATTRS,
    N_NAV,
    N_OBJECTS,
    N_WORLD_ATTRS,
    OBJ,
    OBS_DIM,
    OPEN,
    SPEC,
)
from optlib.envs.kitchen.tasks import VARY_P, Task, get_task, run_recipe, vary_world
from optlib.envs.kitchen.world import World
from optlib.envs.smdp import StepOutcome

DEFAULT_TASK = "put_egg_on_countertop-v000"
STEP_PENALTY = 0.002
SUCCESS_REWARD = 1.0
MAX_STEPS = 500
_FIX_IDX = np.array(SPEC.fixtures)
_HELD_ROW = np.array([1, 1, 0, 0, 0, 0], dtype=np.float32)
_FIXTURES = frozenset(SPEC.fixtures)
_FIXED_KITCHENS: dict[tuple, tuple] = {}


class KitchenState:
    """A live view of the env for options: ``obs``, ``world``, ``pose``, ``t``, ``layout``.

    It follows the env (it is not a copy); use ``env.snapshot()`` to keep a state.
    """

    __slots__ = ("env",)

    def __init__(self, env: KitchenEnv) -> None:
        self.env = env

    @property
    def obs(self) -> np.ndarray:
        return self.env._obs()

    @property
    def world(self) -> World:
        return self.env.world

    @property
    def pose(self) -> int:
        return self.env.pose

    @property
    def t(self) -> int:
        return self.env.t

    @property
    def layout(self) -> Layout:
        return self.env.layout


class KitchenEnv(gym.Env):
    """A procedurally generated iTHOR-like kitchen with one of the recipe tasks.

    ## Action Space
    ``Discrete(44)``: 0-7 navigation (``MoveAhead``, five rotations, ``LookUp``, ``LookDown``),
    8-43 interactions with an object in view (pick up, put, open, close, toggle, slice,
    break...; the action table is in docs/envs/kitchen.md). A failed action costs a step.

    ## Observation Space
    ``Box(0, 1, (680,), float32)``: the thesis's 20 x 34 matrix, row-major: a row per object
    type, 14 attribute columns (isPickedUp, isCooked, ..., visible) and 20 containment columns
    (which object holds it); an object out of view has its row zeroed.

    ## Rewards
    -0.002 per primitive step (``step_penalty``, the thesis's) and +1.0 on the step whose state
    matches the task's goal.

    ## Starting State
    A kitchen drawn from the episode's generator (room, counters, stove, microwave, table,
    fridge, the 13 movable objects on compatible receptacles; or the one kitchen of
    ``layout_seed``), accepted only if the task's recipe works in it and its goal does not hold;
    the agent on a random floor cell and yaw, camera level.

    ## Episode End
    Terminated when the goal state is matched; truncated after ``max_steps`` primitive steps
    (an option's teleport counts one).

    Args:
        task: a task name (``api.task_names()``, or any name of the task grammar).
        layout_seed: if given, every reset uses this one kitchen (geometry and objects; the
            thesis trained in a single scene) and ``reset(seed=...)`` draws only the agent's
            start pose; if None, each reset draws a new kitchen from the episode's generator.
        max_steps: time limit in primitive steps (truncation).
        step_penalty: length penalty per step (the thesis's 0.002).
        room_cells: force the room size (nx, nz) in 0.25 m cells.
        render_mode: "ansi" (text) or "rgb_array" (top-down image).
    """

    metadata = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}
    gamma = 0.99

    def __init__(
        self,
        task: str = DEFAULT_TASK,
        *,
        layout_seed: int | None = None,
        max_steps: int = MAX_STEPS,
        step_penalty: float = STEP_PENALTY,
        room_cells: tuple[int, int] | None = None,
        render_mode: str | None = None,
    ) -> None:
        self.task: Task = get_task(task)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise InvalidInputError(f"unknown render_mode {render_mode!r} (ansi or rgb_array)")
        if int(max_steps) < 1:
            raise InvalidInputError(f"max_steps must be positive, got {max_steps}")
        if room_cells is not None:
            if len(room_cells) != 2 or min(int(c) for c in room_cells) < 1:
                raise InvalidInputError(f"room_cells must be two positive ints, got {room_cells!r}")
            room_cells = (int(room_cells[0]), int(room_cells[1]))
        if layout_seed is not None and (
            not isinstance(layout_seed, (int, np.integer)) or layout_seed < 0
        ):
            raise InvalidInputError(f"layout_seed must be a non-negative int, got {layout_seed!r}")
        self.layout_seed = None if layout_seed is None else int(layout_seed)
        self.max_steps = int(max_steps)
        self.step_penalty = float(step_penalty)
        self.room_cells = room_cells
        self.render_mode = render_mode
        self.action_space = gym.spaces.Discrete(N_ACTIONS)
        self.observation_space = gym.spaces.Box(0.0, 1.0, (OBS_DIM,), dtype=np.float32)
        self._fixed: tuple[Layout, World, tuple[bool, ...]] | None = None
        self.layout: Layout | None = None
        self.world: World | None = None
        self.pose = 0
        self.t = 0
        self.goal: tuple[bool, ...] = ()
        self._state = KitchenState(self)
        self._cache: dict[int, np.ndarray] = {}

    # -- kitchens ------------------------------------------------------------------------------
    def _build(self, rng: np.random.Generator) -> tuple[Layout, World, tuple[bool, ...]]:
        """A kitchen where the task is not yet solved and its recipe works (the goal state is
        the recipe's result on this kitchen, made here in advance)."""
        task, goal = self.task, {}

        def accept(layout: Layout, world: World) -> str:
            if task.satisfied(world):
                return "the goal already holds"
            done = run_recipe(task, world)
            if isinstance(done, str):
                return done
            if not task.satisfied(done):
                return "the recipe does not reach the task's conditions"
            goal["features"] = task.features(done)
            return ""

        layout, world = build_layout(
            rng,
            need_table=task.needs_table,
            room_cells=self.room_cells,
            avoid=task.avoid,
            accept=accept,
        )
        return layout, world, goal["features"]

    def _fixed_kitchen(self) -> tuple[Layout, World, tuple[bool, ...]]:
        """The one kitchen of ``layout_seed``."""
        if self._fixed is None:
            # shared by every env of this process with the same kitchen, so that their
            # per-pose caches warm up once (the layout is never changed, only read)
            key = (self.task.name, self.layout_seed, self.room_cells)
            self._fixed = _FIXED_KITCHENS.get(key)
            if self._fixed is None:
                self._fixed = self._build(np.random.default_rng(self.layout_seed))
                if len(_FIXED_KITCHENS) >= 16:
                    _FIXED_KITCHENS.pop(next(iter(_FIXED_KITCHENS)))
                _FIXED_KITCHENS[key] = self._fixed
        return self._fixed

    def reset(
        self, *, seed: int | None = None, options: dict | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """A new episode; ``options={"vary": True}`` (or a probability) starts part-way along
        the task (:func:`tasks.vary_world`: retrieval's instances; off by default)."""
        super().reset(seed=seed)
        if self.layout_seed is not None:
            layout, world0, goal = self._fixed_kitchen()
        else:
            layout, world0, goal = self._build(self.np_random)
        self.layout, self.world, self.goal = layout, world0.copy(), goal
        self.pose = layout.random_pose(self.np_random)
        if options and options.get("vary"):
            # retrieval's instances: part of the task may be done already (tasks.vary_world);
            # drawn after the kitchen and the pose, which stay those of the default reset
            p = options["vary"]
            p = VARY_P if p is True else float(p)
            self.world = vary_world(self.task, self.world, self.np_random, p)
        self.t = 0
        self._world_changed()
        return self._obs(), {"success": False, "action_ok": True, "failure": ""}

    # -- observations ----------------------------------------------------------------------------
    def _world_changed(self) -> None:
        w = self.world
        full = np.zeros((N_OBJECTS, N_ATTRS + N_OBJECTS), dtype=np.float32)
        full[:, :N_WORLD_ATTRS] = w.attr
        full[:, N_ATTRS:] = w.containment()
        self._full = full
        mov, pts, carried, hidden = [], [], [], []
        for x in np.flatnonzero(w.present & ~FIXTURE_MASK):
            x = int(x)
            if w.carried(x):
                carried.append(x)
            else:
                mov.append(x)
                pts.append(w.root_point(x))
                if w.hidden(x):  # seen through the closed microwave's window, out of reach
                    hidden.append(x)
        self._mov, self._mov_pt, self._carried = np.array(mov, int), np.array(pts, int), carried
        self._hidden = hidden
        self._cache.clear()

    def _obs(self) -> np.ndarray:
        o = self._cache.get(self.pose)
        if o is None:
            feat, _, frows = self.layout.point_features(self.pose)
            vis = np.zeros((N_OBJECTS, 6), dtype=np.float32)
            vis[_FIX_IDX] = frows
            vis[self._mov] = feat[self._mov_pt]
            vis[self._carried] = _HELD_ROW
            vis[self._hidden, 1] = 0.0
            full = self._full.copy()
            full[:, N_WORLD_ATTRS:N_ATTRS] = vis
            full *= vis[:, :1]  # rows of objects out of view are zero
            o = full.reshape(-1)
            self._cache[self.pose] = o
        return o.copy()

    @property
    def state(self) -> KitchenState:
        return self._state

    # -- geometry for options -------------------------------------------------------------------
    def act_points(self, a: int) -> np.ndarray | None:
        """Surface points one of which must be interactable for object action ``a``
        (None: the target is carried, always in reach)."""
        act = SPEC.actions[a]
        x, w = act.target, self.world
        if x in _FIXTURES:
            if act.kind == "put":
                return w.free_points(x)
            return self.layout.fixture_points[x]
        if w.carried(x):
            return None
        p = w.root_point(x)
        return np.array([p]) if p >= 0 else np.zeros(0, dtype=np.int64)

    def can_act(self, a: int) -> bool:
        """True if the target of object action ``a`` is interactable from the current pose."""
        pts = self.act_points(a)
        if pts is None:
            return True
        return len(pts) > 0 and bool(self.layout.point_features(self.pose)[0][pts, 1].any())

    def target_interactable(self, x: int) -> bool:
        if x in _FIXTURES:
            pts = self.layout.fixture_points[x]
            return len(pts) > 0 and bool(self.layout.point_features(self.pose)[0][pts, 1].any())
        return self.world.carried(x) or (
            self.world.root_point(x) >= 0
            and not self.world.hidden(x)
            and bool(self.layout.point_features(self.pose)[0][self.world.root_point(x), 1])
        )

    def _nav(self, pts: np.ndarray | None) -> int:
        if pts is None or len(pts) == 0:
            return -1
        field = self.layout.nav_field(np.asarray(pts, dtype=np.int64))
        d = field[self.pose]
        if d <= 0:
            return -1
        nxt = field[self.layout.trans[self.pose]]
        return int(np.flatnonzero(nxt == d - 1)[0])

    def nav_action_for(self, a: int) -> int:
        """The navigation action on a shortest path to where action ``a`` can be played
        (-1: already there, or unreachable)."""
        return self._nav(self.act_points(a))

    def nav_action_to_target(self, x: int) -> int:
        pts = (
            self.layout.fixture_points[x]
            if x in _FIXTURES
            else self.act_points(SPEC.action_index[f"Pickup{SPEC.objects[x]}"])
        )
        return self._nav(pts)

    # -- stepping --------------------------------------------------------------------------------
    def _object_act(self, a: int) -> str:
        act = SPEC.actions[a]
        pts = self.act_points(a)
        point = -1
        if pts is not None:
            if len(pts) == 0:
                if act.kind == "put" and act.target in _FIXTURES:
                    return f"no free spot on {SPEC.objects[act.target]}"
                return f"{SPEC.objects[act.target]} is not in the kitchen"
            feat, dist, _ = self.layout.point_features(self.pose)
            ok = feat[pts, 1] > 0
            if not ok.any():
                return f"{SPEC.objects[act.target]} is not interactable from here"
            if act.kind == "put" and act.target in _FIXTURES:
                cand = pts[ok]
                point = int(cand[np.argmin(dist[cand])])
        why = self.world.act(act, point)
        if not why:
            self._world_changed()
        return why

    def _advance(self, ok: bool, why: str, changed: bool) -> tuple:
        self.t += 1
        success = changed and self.task.features(self.world) == self.goal
        reward = SUCCESS_REWARD - self.step_penalty if success else -self.step_penalty
        truncated = (not success) and self.t >= self.max_steps
        info = {"success": success, "action_ok": ok, "failure": why}
        return self._obs(), reward, success, truncated, info

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.layout is None:
            raise InvalidInputError("call reset() before step()")
        try:
            a = int(action)
        except (TypeError, ValueError):
            raise InvalidInputError(f"kitchen action must be an int, got {action!r}") from None
        if not 0 <= a < N_ACTIONS:
            raise InvalidInputError(f"kitchen action {a} out of range [0, {N_ACTIONS})")
        if a < N_NAV:
            new = self.layout.move(self.pose, a)
            why = "" if new != self.pose else ("blocked" if a == 0 else "horizon limit")
            self.pose = new
            return self._advance(not why, why, False)
        why = self._object_act(a)
        return self._advance(not why, why, not why)

    # -- the SMDP protocol -------------------------------------------------------------------
    def _outcome(self, out, acts: list[int]) -> StepOutcome:
        obs, r, term, trunc, info = out
        info["acts"] = acts
        return StepOutcome(obs, r, r, term, trunc, 1, [], None, info)

    def wait(self) -> StepOutcome:
        """One primitive step that changes nothing (the cost of an option that cannot start)."""
        return self._outcome(self._advance(True, "", False), [])

    def teleport(self, option: KitchenOption | str) -> StepOutcome:
        """The thesis's teleporting option: jump to the nearest pose from which the target is
        interactable, play the option's acts; one SMDP step with the penalty of one step."""
        if isinstance(option, str):
            option = make_option(option)
        if not isinstance(option, KitchenOption):
            raise InvalidInputError(f"{option!r} is not a Kitchen option (teleport needs one)")
        if self.layout is None:
            raise InvalidInputError("call reset() before teleport()")
        if not option.can_start(self._state):
            return self._outcome(self._advance(False, f"{option.name} cannot start", False), [])
        acts: list[int] = []
        why, changed = "", False
        for _ in range(8):
            a = option.next_act(self.world, self._state)
            if a == DONE:
                break
            if a == FAIL:
                why = why or f"{option.name} cannot go on"
                break
            pts = self.layout.fixture_points[option.target] if a == NAV else self.act_points(a)
            if a == NAV or not self.can_act(a):
                pose = self.layout.nearest_pose(self.pose, pts) if pts is not None else -1
                if pose < 0:
                    why = f"no pose reaches the {SPEC.objects[option.target]}"
                    break
                self.pose = pose
                if a == NAV:
                    continue
            why = self._object_act(a)
            if why:
                break
            acts.append(a)
            changed = True
        return self._outcome(self._advance(not why, why, changed), acts)

    def relocate_agent(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """Put the agent at a random floor cell and yaw (camera level), same kitchen and world."""
        self.pose = self.layout.random_pose(rng if rng is not None else self.np_random)
        return self._obs()

    def snapshot(self) -> dict[str, Any]:
        """Everything needed to come back to this moment (the layout is shared, immutable)."""
        return {
            "layout": self.layout,
            "world": self.world.copy(),
            "pose": self.pose,
            "t": self.t,
            "goal": self.goal,
            "rng": self.np_random.bit_generator.state,
        }

    def restore(self, snap: dict[str, Any]) -> None:
        self.layout, self.world = snap["layout"], snap["world"].copy()
        self.pose, self.t, self.goal = snap["pose"], snap["t"], snap["goal"]
        self.np_random.bit_generator.state = snap["rng"]
        self._world_changed()

    # -- checkpoints -------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The episode as plain data (JSON values and numpy arrays; a training checkpoint holds
        it): the kitchen's geometry (unless ``layout_seed`` rebuilds it), the world, the pose,
        the clock, the goal and the env's generator. :meth:`load_state_dict` puts it back into
        an env made with the same arguments."""
        lay, w = self.layout, self.world
        layout = None
        if lay is not None and self.layout_seed is None:
            layout = {
                "cells": lay.cells,
                "floor": lay.floor,
                "cell_index": lay.cell_index,
                "points": lay.points,
                "point_owner": lay.point_owner,
                "fixture_points": {str(k): v for k, v in lay.fixture_points.items()},
                "has_table": lay.has_table,
                "counter_height": lay.counter_height,
            }
        world = None
        if w is not None:
            world = {
                "present": w.present,
                "attr": w.attr,
                "parent": w.parent,
                "spot": w.spot,
                "occupant": w.occupant,
                "held": int(w.held),
                "microwave_on": bool(w.microwave_on),
            }
        rng = None if self._np_random is None else dict(self._np_random.bit_generator.state)
        return {
            "family": "kitchen",
            "task": self.task.name,
            "layout_seed": self.layout_seed,
            "rng": rng,
            "rng_seed": self._np_random_seed,
            "layout": layout,
            "world": world,
            "pose": int(self.pose),
            "t": int(self.t),
            "goal": [bool(g) for g in self.goal],
        }

    def load_state_dict(self, state: dict[str, Any]) -> np.ndarray | None:
        """Continue the episode :meth:`state_dict` described; returns its observation."""
        if state.get("family") != "kitchen" or state.get("task") != self.task.name:
            raise InvalidInputError(
                f"a {state.get('family')} state of task {state.get('task')!r} cannot restore a "
                f"Kitchen env of task {self.task.name!r}"
            )
        if state["layout_seed"] != self.layout_seed:
            raise InvalidInputError(
                f"a state of layout_seed {state['layout_seed']} cannot restore an env of "
                f"layout_seed {self.layout_seed}"
            )
        if state["rng"] is not None:
            self.np_random.bit_generator.state = state["rng"]
        self._np_random_seed = state["rng_seed"]
        self.pose, self.t = int(state["pose"]), int(state["t"])
        self.goal = tuple(bool(g) for g in state["goal"])
        ws = state["world"]
        if ws is None:
            self.layout, self.world = None, None
            return None
        if self.layout_seed is not None:
            layout = self._fixed_kitchen()[0]
        else:
            ls = state["layout"]
            layout = Layout(
                ls["cells"],
                ls["floor"],
                ls["cell_index"],
                ls["points"],
                ls["point_owner"],
                {int(k): v for k, v in ls["fixture_points"].items()},
                ls["has_table"],
                ls["counter_height"],
            )
        world = World.__new__(World)
        for key in ("present", "attr", "parent", "spot", "occupant"):
            setattr(world, key, np.array(ws[key]))
        world.point_owner, world.fixture_points = layout.point_owner, layout.fixture_points
        world.held, world.microwave_on = int(ws["held"]), bool(ws["microwave_on"])
        self.layout, self.world = layout, world
        self._world_changed()
        return self._obs()

    # -- rendering -------------------------------------------------------------------------------
    def pose_tuple(self) -> tuple[float, float, int, int]:
        """(x, z) in metres, yaw and horizon in degrees."""
        cell, rest = divmod(self.pose, POSES_PER_CELL)
        x, z = self.layout.floor_xz[cell]
        return float(x), float(z), int(rest // N_HZ) * 30, int(HORIZONS[rest % N_HZ])

    def render(self) -> str | np.ndarray | None:
        if self.render_mode == "rgb_array":
            return self._render_rgb()
        if self.render_mode == "ansi":
            return self._render_text()
        return None

    def _where(self, x: int) -> str:
        w = self.world
        if not w.present[x]:
            return "absent"
        if w.held == x:
            return "held"
        if w.parent[x] >= 0:
            return f"in/on {SPEC.objects[w.parent[x]]}"
        return "fixture"

    def _render_text(self) -> str:
        lay = self.layout
        chars = {
            FLOOR: ".",
            COUNTER: "=",
            STOVE: "S",
            TABLE: "T",
            BLOCK: "#",
            MICRO: "M",
            TOASTER: "O",
        }
        nx, nz = lay.shape
        grid = [[chars[int(lay.cells[i, j])] for i in range(nx)] for j in range(nz)]
        for x in np.flatnonzero(self.world.present & ~FIXTURE_MASK):
            p = self.world.root_point(int(x))
            if p >= 0:
                i, j = (lay.points[p, [0, 2]] / GRID).astype(int)
                grid[j][i] = "*"
        cell = (
            int(lay.floor[self.pose // POSES_PER_CELL][0]),
            int(lay.floor[self.pose // POSES_PER_CELL][1]),
        )
        yaw = (self.pose // N_HZ) % N_YAW
        grid[cell[1]][cell[0]] = "^/>\\v/<\\"[_YAW_DIR[yaw]]  # the way MoveAhead goes
        rows = ["".join(r) for r in reversed(grid)]  # north at the top
        x, z, yawd, hz = self.pose_tuple()
        rows.append(f"task {self.task.name}  t={self.t}/{self.max_steps}")
        rows.append(f"agent ({x:.2f}, {z:.2f}) yaw {yawd} horizon {hz}")
        mw = "open" if self.world.attr[OBJ["Microwave"], OPEN] else "closed"
        rows.append(f"microwave {mw}{', on' if self.world.microwave_on else ''}")
        obs = self._obs().reshape(N_OBJECTS, -1)
        for i, name in enumerate(SPEC.objects):
            if i in _FIXTURES or not self.world.present[i]:
                continue
            seen = "interactable" if obs[i, 9] else ("visible" if obs[i, 8] else "")
            rows.append(f"  {name:<13}{self._where(i):<22}{seen}")
        return "\n".join(rows)

    def _render_rgb(self, px: int = 16) -> np.ndarray:
        lay = self.layout
        nx, nz = lay.shape
        colours = {
            FLOOR: (235, 225, 205),
            COUNTER: (150, 150, 160),
            STOVE: (60, 60, 60),
            TABLE: (160, 110, 60),
            BLOCK: (90, 90, 110),
            MICRO: (200, 200, 210),
            TOASTER: (210, 160, 120),
        }
        img = np.zeros((nz * px, nx * px, 3), dtype=np.uint8)
        x0, z0, yawd, _ = self.pose_tuple()
        # field of view: floor cells inside the 90 degree wedge (reach darker within 1.5 m)
        cx = (np.arange(nx) + 0.5) * GRID
        cz = (np.arange(nz) + 0.5) * GRID
        gx, gz = np.meshgrid(cx, cz, indexing="ij")
        rel = (np.degrees(np.arctan2(gx - x0, gz - z0)) - yawd + 180) % 360 - 180
        dist = np.hypot(gx - x0, gz - z0)
        for i in range(nx):
            for j in range(nz):
                c = np.array(colours[int(lay.cells[i, j])], dtype=np.float64)
                if abs(rel[i, j]) <= 45 and dist[i, j] > 0:
                    c = c * 0.75 + np.array([255, 240, 80]) * 0.25 * (
                        1.5 if dist[i, j] <= 1.5 else 1
                    )
                r = nz - 1 - j
                img[r * px : (r + 1) * px, i * px : (i + 1) * px] = np.clip(c, 0, 255)
                img[r * px, i * px : (i + 1) * px] = 120
                img[r * px : (r + 1) * px, i * px] = 120
        rng = np.random.default_rng(0)
        palette = rng.integers(40, 255, size=(N_OBJECTS, 3))
        slots: dict[int, int] = {}
        for x in np.flatnonzero(self.world.present & ~FIXTURE_MASK):
            p = self.world.root_point(int(x))
            if p < 0:
                continue
            i, j = (lay.points[p, [0, 2]] / GRID).astype(int)
            k = slots.get(p, 0)
            slots[p] = k + 1
            r = nz - 1 - j
            oy, ox = r * px + 2 + (k // 2) * (px // 2 - 2), i * px + 2 + (k % 2) * (px // 2 - 2)
            img[oy : oy + px // 3, ox : ox + px // 3] = palette[x]
        ai, aj = x0 / GRID - 0.5, z0 / GRID - 0.5
        ar, ac = (nz - 1 - aj) * px + px / 2, ai * px + px / 2
        yy, xx = np.mgrid[0 : nz * px, 0 : nx * px]
        img[(yy - ar) ** 2 + (xx - ac) ** 2 <= (px * 0.35) ** 2] = (30, 60, 200)
        th = np.radians(yawd)
        for s in np.linspace(0, px * 0.7, 12):
            rr, cc = int(ar - s * np.cos(th)), int(ac + s * np.sin(th))
            if 0 <= rr < img.shape[0] and 0 <= cc < img.shape[1]:
                img[max(rr - 1, 0) : rr + 1, max(cc - 1, 0) : cc + 1] = (200, 30, 30)
        return img
