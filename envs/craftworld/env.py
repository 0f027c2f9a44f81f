"""``CraftWorldEnv``: the thesis's 12x12 crafting gridworld as a gymnasium env (one world).

See ``docs/envs/craftworld.md`` for the action space, the observation layout, the rewards and
the options. The env counts its own time limit (``max_steps`` primitive steps) and implements
the SMDP protocol of :mod:`optlib.envs.smdp` (``state``, ``teleport``, ``wait``, ``gamma``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.envs.craftworld.cookbook import Cookbook, load_cookbook
from optlib.envs.craftworld.options import CraftOption
from optlib.envs.craftworld.variants import RETRIEVAL_VARIANTS, vary
from optlib.envs.craftworld.world import (
    ACTION_NAMES,
    N_ACTIONS,
    SIZE,
    USE,
    World,
    _reach,
    discounts,
    generate,
    obs_dim,
    task_spec,
)
from optlib.envs.options import Option
from optlib.envs.smdp import StepOutcome

REWARDS = ("thesis", "clock")
"""Goal-reward rules. ``thesis`` (the default): +1 on reaching the goal (thesis Sec. 4.1), so an
SMDP learner that discounts each decision by ``gamma**duration`` discounts once. ``clock``: the
earlier ``gamma**t`` on the whole-episode clock (a reward the observation cannot predict, and
discounted twice by such a learner), kept as a named variant for comparison only."""


def goal_rewards(reward: str, gamma: float, max_steps: int) -> np.ndarray:
    """The goal reward by episode clock t = 0..max_steps under rule ``reward`` (both envs)."""
    if reward == "thesis":
        return np.ones(max_steps + 1, dtype=np.float64)
    if reward == "clock":
        return discounts(gamma, max_steps)
    raise InvalidInputError(f"unknown CraftWorld reward {reward!r} (known: {', '.join(REWARDS)})")


def resolve_task(book: Cookbook, task: str) -> str:
    """``task`` if it names a goal of ``book``, else :class:`NotFoundError` naming it."""
    names = [book.kinds[g] for g in book.goals]
    if task not in names:
        raise NotFoundError(f"unknown CraftWorld task {task!r} (known: {', '.join(names)})")
    return task


@dataclass
class Snapshot:
    """Everything ``restore`` needs to put the env back: the world and the rng."""

    world: World
    rng_state: dict
    done: bool


class CraftWorldEnv(gym.Env):
    """One CraftWorld world; the episode's goal is ``task`` (an item of the cookbook).

    ## Action Space
    ``Discrete(5)``: 0 DOWN, 1 UP, 2 LEFT, 3 RIGHT, 4 USE (pick up the primitive ahead, or craft
    at the workshop ahead whatever its recipes allow from the inventory).

    ## Observation Space
    ``Box(0, 1, (2091,), uint8)``: 51 rows of the cookbook's 41 kinds, one-hot or counts present
    - the 5 x 5 cells around the agent, 25 pooled 5 x 5 blocks of the 25 x 25 window around it,
    and the inventory (``obs.py``; docs/envs/craftworld.md draws the layout).

    ## Rewards
    +1 on the step the goal item enters the inventory (``reward="thesis"``, the default;
    ``"clock"`` pays ``gamma**t`` instead), and -0.3 for each primitive picked up that the goal
    never needs. A teleported option's reward is its primitive run's (``StepOutcome``).

    ## Starting State
    ``reset(seed=s)`` draws the whole world from the generator: the 12 x 12 grid's primitives,
    workshops and the agent's cell; ``options={"vary": True}`` draws a world variant (starting
    ingredients, a missing resource, items lying about: ``variants.Variants``).

    ## Episode End
    Terminated when the goal item is in the inventory; truncated after ``max_steps`` primitive
    steps (a teleported option counts every step it stands for).

    Args:
        task: the goal item, e.g. ``"plank"`` or ``"gold"`` (see ``api.task_names()``).
        max_steps: primitive steps before truncation (100, as the thesis).
        gamma: discount of teleported options' rewards (and of the ``clock`` goal reward).
        reward: the goal-reward rule, ``thesis`` (+1) or ``clock`` (``gamma**t``): see
            :data:`REWARDS`.
        render_mode: ``"ansi"`` (text) or ``"rgb_array"``.
        cookbook: path of another cookbook YAML (default: the package's).
    """

    metadata = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}

    def __init__(
        self,
        task: str = "plank",
        *,
        max_steps: int = 100,
        gamma: float = 0.99,
        reward: str = "thesis",
        render_mode: str | None = None,
        cookbook: str | Path | None = None,
    ) -> None:
        self.book = load_cookbook(cookbook)
        self.task = resolve_task(self.book, task)
        if not (isinstance(max_steps, int) and max_steps > 0):
            raise InvalidInputError(f"max_steps must be a positive integer, got {max_steps!r}")
        if not 0.0 < gamma <= 1.0:
            raise InvalidInputError(f"gamma must be in (0, 1], got {gamma!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise InvalidInputError(f"unknown render_mode {render_mode!r} (ansi or rgb_array)")
        self.spec_task = task_spec(self.book, self.task)
        self.max_steps = max_steps
        self.gamma = float(gamma)
        self.reward = reward
        self._goal_reward = goal_rewards(reward, gamma, max_steps).tolist()
        self.render_mode = render_mode
        self.n_kinds = self.book.n_kinds
        self.action_space = gym.spaces.Discrete(N_ACTIONS)
        self.observation_space = gym.spaces.Box(0, 1, (obs_dim(self.n_kinds),), dtype=np.uint8)
        self._world: World | None = None
        self._done = False

    # -- gymnasium ----------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """A new world; ``options={"vary": True}`` (or a ``variants.Variants``) varies it as
        retrieval's instances are (``variants.vary``: ingredients held, a resource missing, a
        pocket open); off by default, so training envs get the default world."""
        super().reset(seed=seed)
        grid, y, x = generate(self.book, self.spec_task, self.np_random)
        held: dict[str, int] = {}
        v = (options or {}).get("vary")
        if v:
            v = RETRIEVAL_VARIANTS if v is True else v
            grid, held = vary(self.book, self.spec_task, grid, y, x, self.np_random, v)
        self._world = World(self.book, self.spec_task, grid, y, x)
        if held:
            for name, n in held.items():
                self._world.inv[self.book.index[name]] = n
            self._world.inventory_changed()
            self._world.obs = self._world.observe()
        self._done = False
        return self._world.obs, self._info()

    def step(self, action):
        world = self._live()
        try:
            a = int(action)
        except (TypeError, ValueError):
            raise InvalidInputError(
                f"CraftWorld action must be an integer, got {action!r}"
            ) from None
        if not 0 <= a < N_ACTIONS or a != action:
            raise InvalidInputError(f"CraftWorld action {action!r} out of range [0, {N_ACTIONS})")
        reward = world.apply(a)
        terminated, truncated, reward = self._score(world, reward)
        world.obs = world.observe()
        return world.obs, reward, terminated, truncated, self._info()

    def _score(self, world: World, reward: float) -> tuple[bool, bool, float]:
        terminated = world.goal_reached
        if terminated:
            reward += self._goal_reward[world.t]
        truncated = not terminated and world.t >= self.max_steps
        self._done = terminated or truncated
        return terminated, truncated, reward

    def _live(self) -> World:
        if self._world is None:
            raise InvalidInputError("CraftWorldEnv.step called before reset()")
        if self._done:
            raise InvalidInputError("the CraftWorld episode is over; call reset()")
        return self._world

    def _info(self) -> dict[str, Any]:
        w = self._world
        return {
            "goal_reached": w.goal_reached,
            "picked": None if w.picked < 0 else self.book.kinds[w.picked],
            "t": w.t,
        }

    # -- the SMDP protocol ---------------------------------------------------------------------
    @property
    def state(self) -> World:
        """The live world (grid, agent, inventory, clock; ``.obs`` is the observation)."""
        if self._world is None:
            raise InvalidInputError("CraftWorldEnv has no state before reset()")
        return self._world

    def teleport(self, option: Option) -> StepOutcome:
        """Run ``option`` to its end as one SMDP step.

        The trajectory is exactly the one primitive mode plays (for the pre-encoded options, the
        shortest path), so the reward, the world and the clock afterwards are the same; the time
        limit cuts it. The pre-encoded options read only the world, so the observations between
        are not built; any other option (a learned one reads ``state.obs``) gets them. An option
        that cannot start costs one step, as :meth:`wait`.
        """
        world = self._live()
        if not option.can_start(world):
            return self.wait()
        if isinstance(option, CraftOption):
            return self._walk(world, option)
        actions: list[int] = []
        total = disc = 0.0
        terminated = truncated = False
        for i in range(option.max_steps):
            a = int(option.policy(world))
            if not 0 <= a < N_ACTIONS:
                raise InvalidInputError(f"option {option.name!r} chose action {a} (0-4 only)")
            r = world.apply(a)
            terminated, truncated, r = self._score(world, r)
            world.obs = world.observe()
            actions.append(a)
            total += r
            disc += self.gamma**i * r
            if terminated or truncated or option.should_stop(world):
                break
        world.obs = world.observe()
        return StepOutcome(
            world.obs, total, disc, terminated, truncated, len(actions), actions, None, self._info()
        )

    def _walk(self, world: World, option: CraftOption) -> StepOutcome:
        """:meth:`teleport` for a pre-encoded option: the same steps as its ``policy`` and
        ``should_stop``, with its distance field looked up once per leg instead of at every
        step (moves leave the grid as it is, so the field stays the one to follow; only a USE
        can end the option or open its second leg)."""
        leg = option.leg(world)
        actions: list[int] = []
        total = disc = 0.0
        terminated = truncated = False
        for i in range(option.max_steps):
            a = leg.descend(world.y * SIZE + world.x, world.facing)
            r = world.apply(a)
            terminated, truncated, r = self._score(world, r)
            actions.append(a)
            total += r
            disc += self.gamma**i * r
            if terminated or truncated:
                break
            if a == USE:
                if world.used_on == option.kind:
                    break
                leg = option.leg(world)
                if leg is None:
                    break
        world.obs = world.observe()
        return StepOutcome(
            world.obs, total, disc, terminated, truncated, len(actions), actions, None, self._info()
        )

    def wait(self) -> StepOutcome:
        """One primitive step that changes nothing but the clock (a failed option's cost)."""
        world = self._live()
        world.t += 1
        world.used_on = world.picked = -1
        terminated, truncated, r = self._score(world, 0.0)
        return StepOutcome(world.obs, r, r, terminated, truncated, 1, [], None, self._info())

    # -- extras for training and tests ---------------------------------------------------------
    def relocate_agent(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """Move the agent to a random free cell it can reach (same world, same clock)."""
        world = self.state
        rng = self.np_random if rng is None else rng
        flat = world.grid.ravel()
        free = 0
        for i in np.flatnonzero(flat == 0).tolist():
            free |= 1 << i
        reach = _reach(free, world.y * SIZE + world.x)
        cells = [i for i in range(SIZE * SIZE) if (reach >> i) & 1]
        cell = cells[int(rng.integers(len(cells)))]
        world.y, world.x = divmod(cell, SIZE)
        world.obs = world.observe()
        return world.obs

    def set_world(
        self,
        grid: np.ndarray,
        y: int,
        x: int,
        *,
        facing: int = 0,
        inventory: dict[str, int] | None = None,
    ) -> np.ndarray:
        """Start an episode in a given world (scripted scenarios, tests); returns its obs.

        ``grid`` is SIZE x SIZE of kind codes (kind index + 1, 0 = empty) with the boundary ring;
        the agent stands at the empty cell (y, x) facing ``facing`` (0-3).
        """
        grid = np.asarray(grid)
        k = self.n_kinds
        if grid.shape != (SIZE, SIZE) or grid.min() < 0 or grid.max() > k:
            raise InvalidInputError(f"a CraftWorld grid is {SIZE}x{SIZE} codes in [0, {k}]")
        ring = np.ones((SIZE, SIZE), dtype=bool)
        ring[1:-1, 1:-1] = False
        if (grid[ring] != self.book.boundary + 1).any():
            raise InvalidInputError("a CraftWorld grid needs its boundary ring")
        if not (0 < y < SIZE - 1 and 0 < x < SIZE - 1) or grid[y, x] != 0:
            raise InvalidInputError(f"the agent must stand on an empty interior cell, not {(y, x)}")
        if facing not in range(4):
            raise InvalidInputError(f"facing must be 0-3, got {facing!r}")
        if self._world is None:
            super().reset()
        world = World(self.book, self.spec_task, grid.astype(np.uint8), int(y), int(x))
        world.facing = int(facing)
        for name, n in (inventory or {}).items():
            world.inv[self.book.kind(name)] = n
        world.inventory_changed()
        world.obs = world.observe()
        self._world, self._done = world, False
        return world.obs

    def snapshot(self) -> Snapshot:
        """A deep copy of the world, the clock and the rng (``restore`` puts it back)."""
        return Snapshot(self.state.copy(), dict(self.np_random.bit_generator.state), self._done)

    def restore(self, snap: Snapshot) -> np.ndarray:
        """Return to ``snap`` (it stays reusable); returns the observation.

        The snapshot must come from an env of the same task and cookbook.
        """
        if not isinstance(snap, Snapshot):
            raise InvalidInputError(
                f"restore needs a CraftWorld snapshot, not {type(snap).__name__}"
            )
        spec, book = snap.world.spec, snap.world.book
        if spec.name != self.task or book.path != self.book.path:
            raise InvalidInputError(
                f"a snapshot of task {spec.name!r} cannot restore an env of task {self.task!r}"
            )
        world = snap.world.copy()
        world.spec, world.book = self.spec_task, self.book  # this env's (cached) objects
        self._world = world
        self.np_random.bit_generator.state = snap.rng_state
        self._done = snap.done
        return self._world.obs

    # -- checkpoints -----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The episode as plain data (JSON values and numpy arrays; a training checkpoint holds
        it): the world, the clock, whether the episode is over, and the env's generator.
        :meth:`load_state_dict` puts it back into an env made with the same arguments."""
        w = self._world
        world = None
        if w is not None:
            world = {
                "grid": w.grid,
                "y": int(w.y),
                "x": int(w.x),
                "facing": int(w.facing),
                "inv": w.inv,
                "t": int(w.t),
                "used_on": int(w.used_on),
                "picked": int(w.picked),
                "obs": w.obs,
            }
        rng = None if self._np_random is None else dict(self._np_random.bit_generator.state)
        return {
            "family": "craftworld",
            "task": self.task,
            "rng": rng,
            "rng_seed": self._np_random_seed,
            "done": bool(self._done),
            "world": world,
        }

    def load_state_dict(self, state: dict[str, Any]) -> np.ndarray | None:
        """Continue the episode :meth:`state_dict` described; returns its observation."""
        if state.get("family") != "craftworld" or state.get("task") != self.task:
            raise InvalidInputError(
                f"a {state.get('family')} state of task {state.get('task')!r} cannot restore a "
                f"CraftWorld env of task {self.task!r}"
            )
        if state["rng"] is not None:
            self.np_random.bit_generator.state = state["rng"]
        self._np_random_seed = state["rng_seed"]
        self._done = bool(state["done"])
        ws = state["world"]
        if ws is None:
            self._world = None
            return None
        grid = np.array(ws["grid"])
        if grid.shape != (SIZE, SIZE):
            raise InvalidInputError(f"a CraftWorld grid is {SIZE}x{SIZE}, not {grid.shape}")
        # The observation caches are rebuilt from the grid: the same rows as kept up to date.
        world = World(self.book, self.spec_task, grid, int(ws["y"]), int(ws["x"]))
        world.facing, world.t = int(ws["facing"]), int(ws["t"])
        world.used_on, world.picked = int(ws["used_on"]), int(ws["picked"])
        world.inv[:] = ws["inv"]
        world.inventory_changed()
        world.obs = np.array(ws["obs"])
        self._world = world
        return world.obs

    # -- rendering ------------------------------------------------------------------------------
    def render(self):
        if self.render_mode == "ansi":
            return render_text(self.state)
        if self.render_mode == "rgb_array":
            return render_rgb(self.state)
        return None

    def action_meanings(self) -> tuple[str, ...]:
        return ACTION_NAMES


def _symbols(book: Cookbook) -> dict[int, str]:
    """Two-letter cell symbols: first + last letter, else the first two, else the index."""
    out: dict[int, str] = {}
    used: set[str] = set()
    for k in book.environment + book.primitives:
        name = book.kinds[k]
        for sym in (name[0] + name[-1], name[:2], f"{k:02d}"):
            if sym not in used:
                break
        out[k] = sym
        used.add(sym)
    out[book.boundary] = "##"
    return out


def render_text(world: World) -> str:
    """The grid (two characters a cell, the agent as ``@`` and an arrow), then the inventory."""
    book = world.book
    sym = _symbols(book)
    arrow = "v^<>"[world.facing]
    lines = []
    for r in range(SIZE):
        row = []
        for c in range(SIZE):
            if (r, c) == (world.y, world.x):
                row.append("@" + arrow)
            else:
                code = int(world.grid[r, c])
                row.append(" ." if code == 0 else sym.get(code - 1, "??"))
        lines.append("".join(row))
    held = ", ".join(f"{book.kinds[k]} x{int(n)}" for k, n in enumerate(world.inv) if n > 0)
    lines.append(f"t={world.t} goal={book.kinds[world.spec.goal]} inventory: {held or '-'}")
    return "\n".join(lines)


def palette(book: Cookbook) -> np.ndarray:
    """(n_kinds + 1, 3) uint8 colours by cell code: dark empty cells, grey boundary, and hues
    spread by the golden ratio over the kinds that lie on the grid."""
    import colorsys

    out = np.full((book.n_kinds + 1, 3), 128, dtype=np.uint8)
    out[0] = (30, 30, 30)
    for i, k in enumerate(book.environment + book.primitives):
        rgb = colorsys.hsv_to_rgb((i * 0.618034) % 1.0, 0.75, 0.95 if i % 2 else 0.7)
        out[k + 1] = [int(255 * v) for v in rgb]
    out[book.boundary + 1] = (90, 90, 90)
    return out


def render_rgb(world: World, cell: int = 16) -> np.ndarray:
    """An RGB image (SIZE*cell square, uint8): a colour per kind, the agent white with a tick."""
    img = palette(world.book)[world.grid].repeat(cell, axis=0).repeat(cell, axis=1)
    y0, x0 = world.y * cell, world.x * cell
    img[y0 + 3 : y0 + cell - 3, x0 + 3 : x0 + cell - 3] = 255
    dy, dx = ((1, 0), (-1, 0), (0, -1), (0, 1))[world.facing]
    cy, cx = y0 + cell // 2 + dy * (cell // 3), x0 + cell // 2 + dx * (cell // 3)
    img[cy - 1 : cy + 2, cx - 1 : cx + 2] = (255, 0, 0)
    return np.ascontiguousarray(img)
