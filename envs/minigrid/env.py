"""BabyAI levels (Farama's ``minigrid`` package) as an optlib env: :class:`BabyAIEnv`.

The level is minigrid's own class (``minigrid.envs.babyai``): its grid generation, its physics
(``step``) and its mission verifier decide everything. This module adds what optlib needs: a
flat ``Box`` observation (the egocentric 7x7x3 view, the direction and the mission, one-hot), a
time limit it counts itself, and the SMDP protocol (``state``, ``teleport``, ``wait``,
``snapshot`` / ``restore``, ``relocate_agent``, ``gamma``; :mod:`optlib.envs.smdp`).

minigrid draws the view with Python objects on every step (about 0.4 ms); here its ``gen_obs``
is switched off on the level and the same view is cut from a numpy copy of the grid kept up to
date cell by cell (``tests/envs/minigrid`` checks it equals minigrid's own ``gen_obs``).

Why one module above 500 lines: one env class, :class:`BabyAIEnv`, and the state it keeps beside
minigrid's level: the grid copy that step, teleport and restore update and the view is cut
from, the world clones behind snapshot / restore and the action log that state_dict replays all
follow the same level; the constants above them are its observation's layout.
"""

from __future__ import annotations

import contextlib
import copy
import io
import itertools
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from minigrid.core.constants import COLOR_NAMES, COLOR_TO_IDX, OBJECT_TO_IDX
from minigrid.envs import babyai as _babyai
from minigrid.envs.babyai.core.verifier import GoToInstr, OpenInstr, PickupInstr, PutNextInstr

from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.envs.smdp import StepOutcome

VIEW = 7
"""Side of the egocentric view (minigrid's ``agent_view_size``)."""
N_TYPES, N_COLORS, N_STATES = len(OBJECT_TO_IDX), len(COLOR_TO_IDX), 3
CELL_DIM = N_TYPES + N_COLORS + N_STATES
VIEW_DIM = VIEW * VIEW * CELL_DIM
N_DIRS = 4
VERBS = ("go_to", "pick_up", "open", "put_next_to")
DESC_TYPES = ("key", "ball", "box", "door")
LOCS = ("left", "right", "front", "behind")
DESC_DIM = (len(DESC_TYPES) + 1) + (N_COLORS + 1)
MISSION_DIM = len(VERBS) + DESC_DIM + (len(LOCS) + 1) + DESC_DIM
OBS_DIM = VIEW_DIM + N_DIRS + MISSION_DIM
N_ACTIONS = 7
LEFT, RIGHT, FORWARD, PICKUP, DROP, TOGGLE, DONE = range(N_ACTIONS)
ACTION_NAMES = ("left", "right", "forward", "pickup", "drop", "toggle", "done")
DIR_VEC = ((1, 0), (0, 1), (-1, 0), (0, -1))
"""minigrid's ``DIR_TO_VEC``: 0 faces +x (right), 1 +y (down), 2 -x, 3 -y."""
OBJ_TYPES = ("key", "ball", "box")
COLORS = tuple(COLOR_NAMES)
WALL, DOOR = OBJECT_TO_IDX["wall"], OBJECT_TO_IDX["door"]
_WALL_CODE = (WALL, COLOR_TO_IDX["grey"], 0)
_EMPTY_CODE = (OBJECT_TO_IDX["empty"], 0, 0)
_PAD = VIEW - 1


@dataclass(frozen=True)
class Level:
    """One task: a BabyAI level class of ``minigrid.envs.babyai`` and its arguments."""

    name: str
    cls: str
    kwargs: tuple[tuple[str, Any], ...]
    max_steps: int
    description: str


LEVELS: dict[str, Level] = {
    lv.name: lv
    for lv in (
        Level("GoToObj", "GoToObj", (), 64, "go to the one object of a room"),
        Level("PickupLoc", "PickupLoc", (), 64, "pick up an object named by colour, type, place"),
        Level("Open", "Open", (), 576, "open a door of a colour in a 3x3 maze of rooms"),
        Level("UnlockLocal", "UnlockLocal", (), 576, "fetch the key, unlock the room's door"),
        Level("UnlockPickup", "UnlockPickup", (), 288, "unlock a door, pick up the box behind"),
        Level(
            "BlockedUnlockPickup",
            "BlockedUnlockPickup",
            (),
            576,
            "move the ball that blocks the door, unlock it, pick up the box behind",
        ),
        Level(
            "KeyCorridorS3R1",
            "KeyCorridor",
            (("room_size", 3), ("num_rows", 1)),
            270,
            "find the key in a side room, unlock the room of the ball, pick it up",
        ),
        Level("PutNextLocal", "PutNextLocal", (), 128, "put an object next to another one"),
    )
}
"""The family's tasks: BabyAI levels whose solutions compose the subgoal options. The time
limits are BabyAI's (``num_navs x room_size^2 x rooms``; UnlockPickup's 8 x 6^2, which
minigrid 3.0.0 drops by a typo)."""

_EYE_D = np.eye(N_DIRS, dtype=np.float32)
_VERSIONS = itertools.count(1)
_ROT = [
    tuple(
        np.rot90(g, -(d + 1)).copy()
        for g in np.meshgrid(np.arange(VIEW), np.arange(VIEW), indexing="ij")
    )
    for d in range(N_DIRS)
]
"""Per direction: window cell -> (i, j) in the unrotated slice (minigrid's rotate_left)."""
_CODES = np.zeros((N_TYPES * N_COLORS * N_STATES, CELL_DIM), dtype=np.float32)
for _t, _c, _s in itertools.product(range(N_TYPES), range(N_COLORS), range(N_STATES)):
    _CODES[(_t * N_COLORS + _c) * N_STATES + _s, [_t, N_TYPES + _c, N_TYPES + N_COLORS + _s]] = 1
_OBS_CACHE_MAX = 4096


def _no_obs() -> None:
    return None


def _walkable(v: Any) -> bool:
    return v is None or v.can_overlap() or (v.type == "door" and not v.is_locked)


def _clone_obj(v: Any, memo: dict[int, Any]) -> Any:
    if v is None or v.type == "wall":  # walls never change: shared
        return v
    got = memo.get(id(v))
    if got is None:
        got = memo[id(v)] = copy.copy(v)
        if getattr(got, "contains", None) is not None:
            got.contains = _clone_obj(got.contains, memo)
    return got


def _clone_world(level: Any, world: dict[str, Any] | None = None) -> dict[str, Any]:
    """A copy of what steps change: the grid's objects and doors, the carried object and the
    mission verifier (which points at those objects: one memo keeps them together). The rooms
    are only read after generation: shared. ``world``: copy that instead of the level's."""
    src = world or {
        "grid": level.grid,
        "carrying": level.carrying,
        "instrs": level.instrs,
        "rooms": level.room_grid,
    }
    memo: dict[int, Any] = {id(level): level}
    grid = copy.copy(src["grid"])
    grid.grid = [_clone_obj(v, memo) for v in src["grid"].grid]
    memo[id(src["grid"])] = grid
    carrying = _clone_obj(src["carrying"], memo)
    instrs = copy.deepcopy(src["instrs"], memo)
    return {"grid": grid, "carrying": carrying, "instrs": instrs, "rooms": src["rooms"]}


def get_level(task: str) -> Level:
    try:
        return LEVELS[task]
    except KeyError:
        raise NotFoundError(
            f"unknown minigrid task {task!r} (known: {', '.join(LEVELS)})"
        ) from None


def _desc_vec(desc: Any, out: np.ndarray) -> None:
    t = DESC_TYPES.index(desc.type) if desc.type in DESC_TYPES else len(DESC_TYPES)
    c = COLOR_TO_IDX.get(desc.color, N_COLORS) if desc.color is not None else N_COLORS
    out[t] = 1.0
    out[len(DESC_TYPES) + 1 + c] = 1.0


def mission_vector(instrs: Any) -> np.ndarray:
    """The mission as a fixed vector: the verb, the (first) object's type and colour (with an
    "any" slot each), its place relative to the start (none, left, right, front, behind) and the
    second object of ``put next to``. Read from the level's verifier, not from the text."""
    out = np.zeros(MISSION_DIM, dtype=np.float32)
    kinds = (GoToInstr, PickupInstr, OpenInstr, PutNextInstr)
    for i, kind in enumerate(kinds):
        if isinstance(instrs, kind):
            out[i] = 1.0
    first = getattr(instrs, "desc", None) or getattr(instrs, "desc_move", None)
    o = len(VERBS)
    if first is not None:
        _desc_vec(first, out[o : o + DESC_DIM])
        loc = getattr(first, "loc", None)
        out[o + DESC_DIM + (LOCS.index(loc) + 1 if loc in LOCS else 0)] = 1.0
    second = getattr(instrs, "desc_fixed", None)
    if second is not None:
        _desc_vec(second, out[o + DESC_DIM + len(LOCS) + 1 :])
    return out


class MiniGridState:
    """A live view of the env for options (not a copy: ``env.snapshot()`` keeps a state).

    ``obs`` is the observation vector; ``level`` is minigrid's level env (grid, agent, carried
    object, mission verifier) that the pre-encoded options read."""

    __slots__ = ("env",)

    def __init__(self, env: BabyAIEnv) -> None:
        self.env = env

    @property
    def obs(self) -> np.ndarray:
        return self.env._obs()

    @property
    def level(self) -> Any:
        return self.env.level

    @property
    def t(self) -> int:
        return self.env.t

    @property
    def carrying(self) -> Any:
        return self.env.level.carrying

    @property
    def pose(self) -> tuple[int, int, int]:
        return self.env.pose


class BabyAIEnv(gym.Env):
    """A BabyAI level of the ``minigrid`` package with a flat observation and options' hooks.

    ## Action Space
    ``Discrete(7)``, minigrid's actions: 0 turn left, 1 turn right, 2 move forward, 3 pick up
    the object in front, 4 drop the carried object in front, 5 toggle (open a door; a locked one
    only while carrying the key of its colour), 6 done (does nothing).

    ## Observation Space
    ``Box(0, 1, (1017,), float32)``: the egocentric 7x7 view (minigrid's ``image``: each cell's
    object type, colour and state, one-hot: 11 + 6 + 3 values per cell, the agent's own cell
    showing what it carries, cells it cannot see all "unseen"), then the direction (one-hot of
    4), then the mission (33 values, :func:`mission_vector`: the verb, the object's type and
    colour, its place, the second object).

    ## Rewards
    1 on the step that completes the mission (minigrid's verifier says "success"), 0 otherwise;
    the discount ``gamma`` (0.99) rewards short solutions. (BabyAI's own reward,
    ``1 - 0.9 t / max_steps``, is in ``info["babyai_reward"]``.)

    ## Starting State
    The level's own generator (``minigrid.envs.babyai``), seeded from the env's generator: the
    rooms, doors, objects, the agent's cell and direction and the mission. ``reset(seed=s)``
    gives the same level for the same ``s``.

    ## Episode End
    Terminated when the verifier reports success (or, for strict missions, failure: then
    ``info["success"]`` is False); truncated after ``max_steps`` primitive steps (the level's
    BabyAI limit, :data:`LEVELS`), counted by the env itself: a teleported option advances the
    clock by the steps it stands for.
    """

    metadata = {"render_modes": ["rgb_array", "ansi"], "render_fps": 10}
    gamma = 0.99

    def __init__(
        self,
        task: str = "UnlockPickup",
        *,
        max_steps: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        self.task = get_level(task).name
        lv = LEVELS[self.task]
        if max_steps is not None and (not isinstance(max_steps, int | np.integer) or max_steps < 1):
            raise InvalidInputError(f"max_steps must be a positive int, got {max_steps!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise InvalidInputError(f"unknown render_mode {render_mode!r} (rgb_array or ansi)")
        self.max_steps = int(max_steps) if max_steps is not None else lv.max_steps
        self.render_mode = render_mode
        kwargs = dict(lv.kwargs)
        self.level = getattr(_babyai, lv.cls)(
            max_steps=max(self.max_steps, lv.max_steps) + 1,
            render_mode="rgb_array" if render_mode == "rgb_array" else None,
            **kwargs,
        )
        self.level.gen_obs = _no_obs  # the view is cut from self._enc instead (see _obs)
        self.action_space = gym.spaces.Discrete(N_ACTIONS)
        self.observation_space = gym.spaces.Box(0.0, 1.0, (OBS_DIM,), np.float32)
        self.t = 0
        self.version = 0
        """Changes whenever the grid does (options key their cached paths on it)."""
        self._enc: np.ndarray | None = None
        self._obs_cache: dict[tuple, np.ndarray] = {}
        self._mission = np.zeros(MISSION_DIM, dtype=np.float32)
        self._log: list[list[int]] = []
        self._episode_seed = 0
        self._state = MiniGridState(self)
        self._objects: tuple[int, dict[tuple[str, str], list[tuple[int, int]]]] | None = None
        self._components: tuple[int, dict[tuple[int, int], int]] | None = None

    # -- gymnasium -------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._episode_seed = int(self.np_random.integers(0, 2**31 - 1))
        self._reset_level(self._episode_seed)
        return self._obs(), {"success": False, "mission": self.level.mission}

    def _reset_level(self, level_seed: int) -> None:
        with contextlib.redirect_stdout(io.StringIO()):  # its rejection sampling prints
            self.level.reset(seed=level_seed)
        self.t = 0
        self._log = []
        self._mission = mission_vector(self.level.instrs)
        self._grid_changed()

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._enc is None:
            raise InvalidInputError("call reset() before step()")
        try:
            a = int(action)
        except (TypeError, ValueError):
            raise InvalidInputError(f"minigrid action must be an int, got {action!r}") from None
        if not 0 <= a < N_ACTIONS:
            raise InvalidInputError(f"minigrid action {a} out of range [0, {N_ACTIONS})")
        reward, terminated, success = self._act(a)
        self.t += 1
        truncated = not terminated and self.t >= self.max_steps
        info = {"success": success, "babyai_reward": reward}
        return self._obs(), 1.0 if success else 0.0, terminated, truncated, info

    def _act(self, a: int) -> tuple[float, bool, bool]:
        """One minigrid step (its physics and its verifier); the grid copy follows."""
        lv = self.level
        front = tuple(int(v) for v in lv.front_pos)
        lv.step_count = min(self.t, lv.max_steps - 1)  # BabyAI's reward reads our clock
        _, reward, terminated, _, _ = lv.step(a)
        self._log.append([a])
        if a in (PICKUP, DROP, TOGGLE):
            self._cell_changed(front)
        return float(reward), bool(terminated), bool(terminated and reward > 0)

    # -- the observation ---------------------------------------------------------------------
    def _grid_changed(self) -> None:
        g = self.level.grid
        enc = np.empty((g.width + 2 * _PAD, g.height + 2 * _PAD, 3), dtype=np.int64)
        enc[:] = _WALL_CODE  # minigrid's slice shows walls outside the grid
        enc[_PAD : _PAD + g.width, _PAD : _PAD + g.height] = g.encode()
        self._enc = enc
        self.version = next(_VERSIONS)
        self._obs_cache.clear()

    def _cell_changed(self, pos: tuple[int, int]) -> None:
        g = self.level.grid
        if not (0 <= pos[0] < g.width and 0 <= pos[1] < g.height):
            return
        v = g.get(*pos)
        self._enc[pos[0] + _PAD, pos[1] + _PAD] = _EMPTY_CODE if v is None else v.encode()
        self.version = next(_VERSIONS)
        self._obs_cache.clear()

    def view(self) -> np.ndarray:
        """The egocentric view (7, 7, 3) int: minigrid's ``gen_obs()["image"]``, cut from the
        grid copy (the same slice, rotation and visibility rule)."""
        lv = self.level
        x, y = int(lv.agent_pos[0]), int(lv.agent_pos[1])
        d = int(lv.agent_dir)
        h = VIEW // 2
        top = ((x, y - h), (x - h, y), (x - VIEW + 1, y - h), (x - h, y - VIEW + 1))[d]
        ri, rj = _ROT[d]
        win = self._enc[ri + (top[0] + _PAD), rj + (top[1] + _PAD)]
        win[h, VIEW - 1] = _EMPTY_CODE  # the agent's cell (the carried object: below)
        types, states = win[:, :, 0], win[:, :, 2]
        opaque = ((types == WALL) | ((types == DOOR) & (states != 0))).tolist()
        mask = [[False] * VIEW for _ in range(VIEW)]
        mask[h][VIEW - 1] = True
        for j in range(VIEW - 1, -1, -1):  # minigrid's Grid.process_vis, on lists
            for i in range(VIEW - 1):
                if not mask[i][j] or opaque[i][j]:
                    continue
                mask[i + 1][j] = True
                if j > 0:
                    mask[i + 1][j - 1] = True
                    mask[i][j - 1] = True
            for i in range(VIEW - 1, 0, -1):
                if not mask[i][j] or opaque[i][j]:
                    continue
                mask[i - 1][j] = True
                if j > 0:
                    mask[i - 1][j - 1] = True
                    mask[i][j - 1] = True
        if lv.carrying is not None:
            win[h, VIEW - 1] = lv.carrying.encode()
        win[~np.array(mask)] = 0
        return win

    def _obs(self) -> np.ndarray:
        if self._enc is None:
            return np.zeros(OBS_DIM, dtype=np.float32)
        carried = self.level.carrying
        key = (*self.pose, None if carried is None else id(carried))
        out = self._obs_cache.get(key)
        if out is None:  # the view depends on the grid (version), the pose and the carried
            img = self.view().reshape(-1, 3)
            out = np.empty(OBS_DIM, dtype=np.float32)
            idx = (img[:, 0] * N_COLORS + img[:, 1]) * N_STATES + img[:, 2]
            out[:VIEW_DIM] = _CODES[idx].reshape(-1)
            out[VIEW_DIM : VIEW_DIM + N_DIRS] = _EYE_D[key[2]]
            out[VIEW_DIM + N_DIRS :] = self._mission
            if len(self._obs_cache) >= _OBS_CACHE_MAX:
                self._obs_cache.clear()
            self._obs_cache[key] = out
        return out.copy()

    # -- what options read -------------------------------------------------------------------
    @property
    def state(self) -> MiniGridState:
        return self._state

    @property
    def pose(self) -> tuple[int, int, int]:
        lv = self.level
        return int(lv.agent_pos[0]), int(lv.agent_pos[1]), int(lv.agent_dir)

    def objects(self) -> dict[tuple[str, str], list[tuple[int, int]]]:
        """(type, colour) -> positions of the objects and doors on the grid (not the carried
        one), cached until the grid changes."""
        if self._objects is None or self._objects[0] != self.version:
            found: dict[tuple[str, str], list[tuple[int, int]]] = {}
            g = self.level.grid
            for i, v in enumerate(g.grid):
                if v is not None and v.type in (*OBJ_TYPES, "door"):
                    found.setdefault((v.type, v.color), []).append((i % g.width, i // g.width))
            self._objects = (self.version, found)
        return self._objects[1]

    # -- the SMDP protocol -------------------------------------------------------------------
    def wait(self) -> StepOutcome:
        """One primitive step that changes nothing (what an option that cannot start costs)."""
        self.t += 1
        self._log.append([-1])
        return StepOutcome(self._obs(), 0.0, 0.0, False, self.t >= self.max_steps, 1)

    def teleport(self, option: Any) -> StepOutcome:
        """Run ``option``'s planned path (a shortest one, found once) as one SMDP step: the
        level's own ``step`` plays each action (without drawing views), the clock advances by
        the path's length. An option that cannot start, or finds no path, costs a wait."""
        if self._enc is None:
            raise InvalidInputError("call reset() before teleport()")
        path_fn = getattr(option, "path", None)
        if path_fn is None:
            raise InvalidInputError(f"{option!r} is not a minigrid option (teleport needs one)")
        if not option.can_start(self._state):
            return self.wait()
        path = path_fn(self)
        if path is None:
            return self.wait()
        actions: list[int] = []
        total = disc = 0.0
        term = trunc = False
        for i, a in enumerate(path):
            r, term = self._step3(a)
            actions.append(a)
            total += r
            disc += self.gamma**i * r
            if term:
                break
            if self.t >= self.max_steps:
                trunc = True
                break
        info = {"success": bool(term and total > 0)}
        return StepOutcome(self._obs(), total, disc, term, trunc, len(actions), actions, None, info)

    def _step3(self, a: int) -> tuple[float, bool]:
        _, terminated, success = self._act(a)
        self.t += 1
        return (1.0 if success else 0.0), terminated

    def snapshot(self) -> dict[str, Any]:
        """A copy of the moment (grid, agent, carried object, verifier, clock, generators)."""
        lv = self.level
        world = _clone_world(lv)
        return {
            "world": world,
            "pos": tuple(int(v) for v in lv.agent_pos),
            "dir": int(lv.agent_dir),
            "t": self.t,
            "mission": lv.mission,
            "log": [list(e) for e in self._log],
            "episode_seed": self._episode_seed,
            "rng": self.np_random.bit_generator.state,
            "level_rng": lv.np_random.bit_generator.state,
        }

    def restore(self, snap: dict[str, Any]) -> np.ndarray:
        lv = self.level
        world = _clone_world(lv, snap["world"])
        lv.grid, lv.carrying, lv.instrs = world["grid"], world["carrying"], world["instrs"]
        lv.room_grid = world["rooms"]
        lv.agent_pos, lv.agent_dir = snap["pos"], snap["dir"]
        lv.mission = lv.surface = snap["mission"]
        self.t = snap["t"]
        self._log = [list(e) for e in snap["log"]]
        self._episode_seed = snap["episode_seed"]
        self.np_random.bit_generator.state = snap["rng"]
        lv.np_random.bit_generator.state = snap["level_rng"]
        self._mission = mission_vector(lv.instrs)
        self._grid_changed()
        return self._obs()

    def component(self, cell: tuple[int, int]) -> int:
        """The label of the walkable region ``cell`` lies in (-1: not walkable): cells joined
        through free cells and open or closed unlocked doors, not locked ones. Cached until
        the grid changes; options ask it whether their target is within reach."""
        if self._components is None or self._components[0] != self.version:
            g = self.level.grid
            labels: dict[tuple[int, int], int] = {}
            for i, v in enumerate(g.grid):
                start = (i % g.width, i // g.width)
                if start in labels or not _walkable(v):
                    continue
                label, todo = len(labels), [start]
                labels[start] = label
                while todo:
                    x, y = todo.pop()
                    for dx, dy in DIR_VEC:
                        n = (x + dx, y + dy)
                        if n not in labels and 0 <= n[0] < g.width and 0 <= n[1] < g.height:
                            if _walkable(g.get(*n)):
                                labels[n] = label
                                todo.append(n)
            self._components = (self.version, labels)
        return self._components[1].get(cell, -1)

    def reachable_cells(self) -> list[tuple[int, int]]:
        """The empty cells the agent can walk to from where it stands (through open and closed
        unlocked doors, not locked ones), in grid order."""
        g = self.level.grid
        start = (int(self.level.agent_pos[0]), int(self.level.agent_pos[1]))
        seen, todo = {start}, [start]
        while todo:
            x, y = todo.pop()
            for dx, dy in DIR_VEC:
                n = (x + dx, y + dy)
                if n in seen or not (0 <= n[0] < g.width and 0 <= n[1] < g.height):
                    continue
                v = g.get(*n)
                if v is None or v.can_overlap() or (v.type == "door" and not v.is_locked):
                    seen.add(n)
                    todo.append(n)
        return sorted((c for c in seen if g.get(*c) is None), key=lambda c: (c[1], c[0]))

    def relocate_agent(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """Put the agent on a random empty cell it could walk to (never behind a locked door
        or into a closed-off room), facing a random way; same world and mission."""
        rng = rng if rng is not None else self.np_random
        # boxed in (on an open door between a ball and a key, say): it stays where it is
        free = self.reachable_cells() or [tuple(int(v) for v in self.level.agent_pos)]
        pos = free[int(rng.integers(0, len(free)))]
        d = int(rng.integers(0, N_DIRS))
        self._place(pos, d)
        self._log.append([-2, pos[0], pos[1], d])
        return self._obs()

    def _place(self, pos: tuple[int, int], d: int) -> None:
        self.level.agent_pos, self.level.agent_dir = pos, d

    # -- checkpoints -------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The episode as plain data: the level's seed and every action, wait and relocation
        since the reset (minigrid is deterministic: replaying them rebuilds the moment)."""
        rng = None if self._np_random is None else dict(self._np_random.bit_generator.state)
        return {
            "family": "minigrid",
            "task": self.task,
            "rng": rng,
            "rng_seed": self._np_random_seed,
            "episode_seed": self._episode_seed,
            "log": [list(e) for e in self._log] if self._enc is not None else None,
        }

    def load_state_dict(self, state: dict[str, Any]) -> np.ndarray | None:
        if state.get("family") != "minigrid" or state.get("task") != self.task:
            raise InvalidInputError(
                f"a {state.get('family')} state of task {state.get('task')!r} cannot restore a "
                f"minigrid env of task {self.task!r}"
            )
        if state["log"] is None:
            return None
        self._reset_level(int(state["episode_seed"]))
        self._episode_seed = int(state["episode_seed"])
        for entry in state["log"]:
            if entry[0] == -1:
                self.t += 1
            elif entry[0] == -2:
                self._place((int(entry[1]), int(entry[2])), int(entry[3]))
            else:
                self._act(int(entry[0]))
                self.t += 1
        self._log = [list(e) for e in state["log"]]
        if state["rng"] is not None:
            self.np_random.bit_generator.state = state["rng"]
        self._np_random_seed = state["rng_seed"]
        return self._obs()

    # -- rendering ---------------------------------------------------------------------------
    def render(self) -> str | np.ndarray | None:
        if self.render_mode == "rgb_array":
            return self.level.render()
        if self.render_mode == "ansi":
            return f"{self.level.pprint_grid()}\nmission: {self.level.mission}  t={self.t}"
        return None

    def close(self) -> None:
        self.level.close()
