"""The MiniGrid family's pre-encoded options: BabyAI's subgoals, one per object and colour.

* ``go_to_<colour>_<type>`` - face the nearest such object (or door): BabyAI's "go to";
* ``pick_up_<colour>_<type>`` - walk to it and pick it up (hands empty);
* ``open_<colour>_door`` - walk to the nearest closed door of the colour and open it (a locked
  one only with its key in hand);
* ``drop`` - put the carried object down on the nearest free cell that blocks no door;
* ``put_next_to_<colour>_<type>`` - drop the carried object on a free cell beside that object.

Every option plans a shortest path over (cell, direction) once (Dijkstra: turning and moving
cost 1 step, walking through a closed unlocked door costs its toggle too; locked doors and
objects block) and plays it: in teleport mode the env runs the whole path as one SMDP step
(:meth:`BabyAIEnv.teleport`), in primitive mode ``policy`` returns its actions one by one
(re-planning when the world or the agent is not where the plan expects).
"""

from __future__ import annotations

import heapq
from collections.abc import Callable
from typing import Any

from optlib.core.errors import NotFoundError
from optlib.envs.minigrid.env import (
    COLORS,
    DIR_VEC,
    DONE,
    DROP,
    FORWARD,
    LEFT,
    N_ACTIONS,
    OBJ_TYPES,
    PICKUP,
    RIGHT,
    TOGGLE,
    BabyAIEnv,
    MiniGridState,
)
from optlib.envs.options import Option

Goal = Callable[[int, int, int], bool]
"""(x, y, direction) -> whether the agent, standing there, is where the option's act goes."""

FREE, BLOCKED, CLOSED_DOOR = 0, 1, 2
MAX_STEPS = 200


def _passable(env: BabyAIEnv) -> list[list[int]]:
    """Per cell: FREE (walk in), CLOSED_DOOR (toggle, then walk in) or BLOCKED; cached by the
    grid's version."""
    cached = getattr(env, "_pass_cache", None)
    if cached is not None and cached[0] == env.version:
        return cached[1]
    g = env.level.grid
    out = [[BLOCKED] * g.height for _ in range(g.width)]
    for i, v in enumerate(g.grid):
        x, y = i % g.width, i // g.width
        if v is None or v.can_overlap():
            out[x][y] = FREE
        elif v.type == "door" and not v.is_locked:
            out[x][y] = CLOSED_DOOR
    env._pass_cache = (env.version, out)
    return out


def shortest_path(env: BabyAIEnv, goal: Goal) -> tuple[list[int], list[tuple]] | None:
    """The actions of a shortest way to a pose where ``goal`` holds, and the pose before each
    action; ``([], [])`` if it holds already, None if no pose is reachable."""
    start = env.pose
    if goal(*start):
        return [], []
    passable = _passable(env)
    w, h = len(passable), len(passable[0])
    dist = {start: 0}
    parent: dict[tuple, tuple[tuple, tuple[int, ...]]] = {}
    heap = [(0, start)]
    while heap:
        c, s = heapq.heappop(heap)
        if c > dist[s]:
            continue
        if s != start and goal(*s):
            actions: list[int] = []
            poses: list[tuple] = []
            while s != start:
                prev, acts = parent[s]
                actions[:0] = acts
                poses[:0] = [prev] * len(acts)
                s = prev
            return actions, poses
        x, y, d = s
        dx, dy = DIR_VEC[d]
        fx, fy = x + dx, y + dy
        nexts = [((x, y, (d - 1) % 4), (LEFT,), 1), ((x, y, (d + 1) % 4), (RIGHT,), 1)]
        if 0 <= fx < w and 0 <= fy < h:
            p = passable[fx][fy]
            if p == FREE:
                nexts.append(((fx, fy, d), (FORWARD,), 1))
            elif p == CLOSED_DOOR:
                nexts.append(((fx, fy, d), (TOGGLE, FORWARD), 2))
        for ns, acts, cost in nexts:
            nc = c + cost
            if nc < dist.get(ns, 1 << 30):
                dist[ns] = nc
                parent[ns] = (s, acts)
                heapq.heappush(heap, (nc, ns))
    return None


def _front(x: int, y: int, d: int) -> tuple[int, int]:
    return x + DIR_VEC[d][0], y + DIR_VEC[d][1]


class MiniGridOption(Option):
    """A BabyAI subgoal: ``verb`` (go_to, pick_up, open, drop, put_next_to) on an object
    ``(obj_type, color)`` (none for ``drop``)."""

    max_steps = MAX_STEPS

    def __init__(self, verb: str, obj_type: str | None = None, color: str | None = None) -> None:
        self.verb, self.obj_type, self.color = verb, obj_type, color
        self.name = verb if obj_type is None else f"{verb}_{color}_{obj_type}"
        if verb == "open":
            self.name = f"open_{color}_door"
        self._plans: dict[int, tuple[int, int, list[int], list[tuple], bool]] = {}

    # -- what the option is about ------------------------------------------------------------
    def _is_target(self, v: Any) -> bool:
        return v is not None and v.type == self.obj_type and v.color == self.color

    def _targets(self, env: BabyAIEnv) -> list[tuple[int, int]]:
        return env.objects().get((self.obj_type, self.color), [])

    def goal(self, env: BabyAIEnv, relaxed: bool = False) -> Goal:
        """Where the option's last act is played from (``relaxed``: ``drop`` may use a cell
        beside a door, where every free cell is: KeyCorridorS3R1's one-cell rooms)."""
        g = env.level.grid
        carrying = env.level.carrying
        if self.verb in ("go_to", "pick_up"):
            targets = set(self._targets(env))
            return lambda x, y, d: _front(x, y, d) in targets
        if self.verb == "open":
            key = carrying is not None and carrying.type == "key" and carrying.color == self.color
            doors = {
                p
                for p in self._targets(env)
                if not g.get(*p).is_open and (key or not g.get(*p).is_locked)
            }
            return lambda x, y, d: _front(x, y, d) in doors
        doors = {p for (t, _), ps in env.objects().items() if t == "door" for p in ps}
        if self.verb == "drop":

            def ok(x: int, y: int, d: int) -> bool:
                fx, fy = _front(x, y, d)
                if not (0 <= fx < g.width and 0 <= fy < g.height) or g.get(fx, fy) is not None:
                    return False
                return relaxed or not any((fx + a, fy + b) in doors for a, b in DIR_VEC)

            return ok
        targets = set(self._targets(env))  # put_next_to

        def beside(x: int, y: int, d: int) -> bool:
            fx, fy = _front(x, y, d)
            if not (0 <= fx < g.width and 0 <= fy < g.height) or g.get(fx, fy) is not None:
                return False
            return any((fx + a, fy + b) in targets for a, b in DIR_VEC)

        return beside

    def final_act(self) -> int:
        return {
            "go_to": DONE,
            "pick_up": PICKUP,
            "open": TOGGLE,
            "drop": DROP,
            "put_next_to": DROP,
        }[self.verb]

    def path(self, env: BabyAIEnv) -> list[int] | None:
        """The primitive actions of the option from here (None: nothing reachable)."""
        found = shortest_path(env, self.goal(env))
        if found is None and self.verb == "drop":
            found = shortest_path(env, self.goal(env, relaxed=True))
        if found is None:
            return None
        actions, _ = found
        if self.verb == "go_to" and actions:
            return actions  # the last move already faces the object
        return [*actions, self.final_act()]

    # -- the Option interface ----------------------------------------------------------------
    def can_start(self, state: MiniGridState) -> bool:
        env = state.env
        carrying = env.level.carrying
        if self.verb == "drop":
            return carrying is not None
        targets = self._targets(env)
        if not targets:
            return False
        if self.verb == "go_to":
            return True
        if self.verb == "pick_up":
            return carrying is None
        if self.verb == "put_next_to":
            return carrying is not None
        key = carrying is not None and carrying.type == "key" and carrying.color == self.color
        g = env.level.grid
        return any(
            not g.get(*p).is_open and (key or not g.get(*p).is_locked) for p in targets
        )  # open

    def available(self, state: MiniGridState) -> bool:
        """Where it can start and its target is within reach (a cell beside it lies in the
        agent's walkable region: not behind a locked door); ``go_to`` not while facing it."""
        if not self.can_start(state):
            return False
        env = state.env
        if self.verb == "drop":
            return True
        x, y, d = env.pose
        if self.verb == "go_to":  # already facing it: pointless
            g = env.level.grid
            f = _front(x, y, d)
            if 0 <= f[0] < g.width and 0 <= f[1] < g.height and self._is_target(g.get(*f)):
                return False
        here = env.component((x, y))
        return any(
            env.component((p[0] + a, p[1] + b)) == here
            for p in self._targets(env)
            for a, b in DIR_VEC
        )

    def policy(self, state: MiniGridState) -> int:
        env = state.env
        key = id(env)
        plan = self._plans.get(key)
        pose = env.pose
        if plan is not None:
            t0, version, actions, poses, stuck = plan
            i = env.t - t0
            if version == env.version and 0 <= i < len(actions) and poses[i] == pose:
                return actions[i]
        actions = self.path(env)
        if actions is None:
            self._plans[key] = (env.t, env.version, [DONE], [pose], True)
            return DONE
        if len(self._plans) > 64:
            self._plans.clear()
        self._plans[key] = (env.t, env.version, actions, self._fill(pose, actions), False)
        return actions[0]

    @staticmethod
    def _fill(start: tuple, actions: list[int]) -> list[tuple]:
        """The pose before each action, worked out from the start (moves only change it)."""
        out, (x, y, d) = [], start
        for a in actions:
            out.append((x, y, d))
            if a == LEFT:
                d = (d - 1) % 4
            elif a == RIGHT:
                d = (d + 1) % 4
            elif a == FORWARD:
                x, y = _front(x, y, d)
        return out

    def should_stop(self, state: MiniGridState) -> bool:
        env = state.env
        plan = self._plans.get(id(env))
        if plan is not None and plan[4] and plan[1] == env.version:
            return True  # nowhere to go
        carrying = env.level.carrying
        if self.verb == "pick_up":
            return self._is_target(carrying)
        if self.verb in ("drop", "put_next_to"):
            return carrying is None
        g = env.level.grid
        f = _front(*env.pose)
        inside = 0 <= f[0] < g.width and 0 <= f[1] < g.height
        front = g.get(*f) if inside else None
        if self.verb == "go_to":
            return self._is_target(front)
        return self._is_target(front) and front.is_open  # open

    def action_probs(self, state: MiniGridState, n_actions: int = N_ACTIONS):
        return super().action_probs(state, n_actions)

    # -- the library row ---------------------------------------------------------------------
    def spec(self) -> dict[str, Any]:
        what = "" if self.obj_type is None else f"the {self.color} {self.obj_type}"
        text = {
            "go_to": f"Go to {what}: face the nearest one (BabyAI's GoTo subgoal).",
            "pick_up": f"Walk to {what} and pick it up (hands empty).",
            "open": f"Walk to the nearest closed {self.color} door and open it (a locked one "
            f"with the {self.color} key in hand).",
            "drop": "Put the carried object down on the nearest free cell that blocks no door.",
            "put_next_to": f"Drop the carried object on a free cell beside {what}.",
        }[self.verb]
        target = None if self.obj_type is None else {"type": self.obj_type, "color": self.color}
        init = {
            "go_to": {"type": "object_present", "object": target},
            "pick_up": {"type": "hands_empty_and_present", "object": target},
            "open": {"type": "closed_door_present", "object": target, "locked_needs_key": True},
            "drop": {"type": "carrying"},
            "put_next_to": {"type": "carrying_and_present", "object": target},
        }[self.verb]
        term = {
            "go_to": {"type": "facing", "object": target},
            "pick_up": {"type": "carrying", "object": target},
            "open": {"type": "door_open", "object": target},
            "drop": {"type": "hands_empty"},
            "put_next_to": {"type": "next_to", "object": target},
        }[self.verb]
        return {
            "name": self.name,
            "kind": "scripted",
            "description": text,
            "initiation": init,
            "termination": term,
            "action_space": {"type": "Discrete", "n": N_ACTIONS},
            "tags": ["pre-encoded", "minigrid", "babyai", self.verb],
        }


def _build() -> dict[str, MiniGridOption]:
    out: list[MiniGridOption] = []
    for t in (*OBJ_TYPES, "door"):
        out += [MiniGridOption("go_to", t, c) for c in COLORS]
    for t in OBJ_TYPES:
        out += [MiniGridOption("pick_up", t, c) for c in COLORS]
    out += [MiniGridOption("open", "door", c) for c in COLORS]
    out.append(MiniGridOption("drop"))
    for t in OBJ_TYPES:
        out += [MiniGridOption("put_next_to", t, c) for c in COLORS]
    return {o.name: o for o in out}


_OPTIONS = _build()


def option_names() -> list[str]:
    return list(_OPTIONS)


def all_options() -> list[MiniGridOption]:
    return list(_OPTIONS.values())


def make_option(name: str) -> MiniGridOption:
    try:
        return _OPTIONS[name]
    except KeyError:
        raise NotFoundError(
            f"unknown minigrid option {name!r} (e.g. pick_up_red_key, open_red_door, drop)"
        ) from None
