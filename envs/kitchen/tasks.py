"""Kitchen tasks: the thesis's Table 5, a grammar of further recipe tasks, goals and a planner.

A task is a recipe (an option sequence) plus reward conditions: ``("in", x, y)`` (x directly
on/in y) or ``("attr", x, column)`` (a world attribute of x is set). Names:

* the six Table 5 names (``put_egg_on_plate-v000``, ...);
* ``put_<x>_on_<y>-v000``, ``serve_coffee_<c>_on_<y>-v000``, ``microwave_<egg|eggcracked>_to_<y>-v000``,
  ``toast_bread_to_<y>-v000``, ``slice_apple_on_<y>-v000``, ``fry_egg_in_<pan|pot>-v000``;
* ``A+B``: two of those over disjoint objects, done in either order (recipe A then B).
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass

import numpy as np

from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.envs.kitchen.options import all_options, make_option
from optlib.envs.kitchen.spec import (
    BROKEN,
    COFFEE,
    COOKED,
    N_OBJECTS,
    N_WORLD_ATTRS,
    OBJ,
    OPEN,
    SLICED,
    SPEC,
)
from optlib.envs.kitchen.world import World

GOAL_DIM = N_OBJECTS * N_OBJECTS + N_OBJECTS * N_WORLD_ATTRS
_ATTR_COL = {SPEC.attributes[i]: i for i in range(N_WORLD_ATTRS)}
_SHARED = frozenset(OBJ[o] for o in ("CounterTop", "DiningTable", "StoveBurner"))
_FAMILY = {OBJ["Egg"]: OBJ["EggCracked"], OBJ["EggCracked"]: OBJ["Egg"]}
_FAMILY.update({OBJ["Bread"]: OBJ["BreadSliced"], OBJ["BreadSliced"]: OBJ["Bread"]})


@dataclass(frozen=True)
class Task:
    """A recipe and the reward conditions it achieves."""

    name: str
    recipe: tuple[str, ...]
    conditions: tuple[tuple[str, int, int], ...]

    @property
    def objects(self) -> frozenset[int]:
        """Objects the task's recipe or conditions mention."""
        out = {c[1] for c in self.conditions}
        out |= {c[2] for c in self.conditions if c[0] == "in"}
        for o in self.recipe:
            out |= make_option(o).objects
        return frozenset(out)

    @property
    def needs_table(self) -> bool:
        return OBJ["DiningTable"] in self.objects

    @property
    def avoid(self) -> set[tuple[int, int]]:
        """(x, y) pairs the initial kitchen must not already have (the goal, or part of it,
        would hold: an Egg on the counter is an EggCracked on the counter after one break)."""
        out = {(c[1], c[2]) for c in self.conditions if c[0] == "in"}
        return out | {(_FAMILY[x], y) for x, y in out if x in _FAMILY}

    def satisfied(self, world: World) -> bool:
        return all(_holds(world, c) for c in self.conditions)

    def features(self, world: World) -> tuple[bool, ...]:
        """The task's relevant part of a world (compared against the goal state's)."""
        return tuple(_holds(world, c) for c in self.conditions)


def _holds(world: World, c: tuple[str, int, int]) -> bool:
    if c[0] == "in":
        return bool(world.present[c[1]] and world.parent[c[1]] == c[2])
    return bool(world.attr[c[1], c[2]])


def _n(o: str) -> int:
    return SPEC.obj(o)


def _lname(i: int) -> str:
    return SPEC.objects[i].lower()


def _from_yaml(name: str, raw: dict) -> Task:
    conds = []
    for c in raw["conditions"]:
        if c[0] == "in":
            conds.append(("in", _n(c[1]), _n(c[2])))
        else:
            if c[0] not in _ATTR_COL:
                raise InvalidInputError(f"kitchen.yaml: task {name}: unknown attribute {c[0]!r}")
            conds.append(("attr", _n(c[1]), _ATTR_COL[c[0]]))
    for o in raw["recipe"]:
        make_option(o)
    return Task(name, tuple(raw["recipe"]), tuple(conds))


TABLE5: tuple[str, ...] = tuple(SPEC.tasks)


def _compatible(x: int, exclude: tuple[str, ...] = ()) -> list[int]:
    return [
        y
        for y in SPEC.receptacles
        if SPEC.compatible[x, y] and y != x and SPEC.objects[y] not in exclude
    ]


@functools.cache
def _templates() -> dict[str, Task]:
    out: dict[str, Task] = {}
    initial = [x for x in SPEC.pickupable if x not in SPEC.spawned]
    for x in initial:
        for y in _compatible(x):
            n = f"put_{_lname(x)}_on_{_lname(y)}-v000"
            out[n] = Task(n, (f"pickup_{_lname(x)}", f"puton_{_lname(y)}"), (("in", x, y),))
    for c in sorted(SPEC.fillable):
        for y in _compatible(c, ("Microwave",)):
            n = f"serve_coffee_{_lname(c)}_on_{_lname(y)}-v000"
            recipe = (f"fill_{_lname(c)}_with_coffee", f"pickup_{_lname(c)}", f"puton_{_lname(y)}")
            out[n] = Task(n, recipe, (("in", c, y), ("attr", c, COFFEE)))
    mw = OBJ["Microwave"]
    for x in (OBJ["Egg"], OBJ["EggCracked"]):
        lx = _lname(x)
        for y in _compatible(x, ("Microwave",)):
            n = f"microwave_{lx}_to_{_lname(y)}-v000"
            head = ("break_egg",) if x == OBJ["EggCracked"] else ()
            recipe = (*head, f"pickup_{lx}", "puton_microwave", "cookon_microwave", f"pickup_{lx}")
            conds = [("in", x, y), ("attr", x, COOKED), ("attr", mw, OPEN)]
            if head:
                conds.append(("attr", OBJ["Egg"], BROKEN))
            out[n] = Task(n, (*recipe, f"puton_{_lname(y)}"), tuple(conds))
    bs = OBJ["BreadSliced"]
    for y in _compatible(bs, ("Microwave", "Toaster")):
        n = f"toast_bread_to_{_lname(y)}-v000"
        recipe = ("slice_bread", "pickup_breadsliced", "puton_toaster", "cookon_toaster")
        recipe += ("pickup_breadsliced", f"puton_{_lname(y)}")
        out[n] = Task(
            n, recipe, (("in", bs, y), ("attr", bs, COOKED), ("attr", OBJ["Bread"], SLICED))
        )
    apple = OBJ["Apple"]
    for y in _compatible(apple, ("Microwave",)):
        n = f"slice_apple_on_{_lname(y)}-v000"
        recipe = ("pickup_apple", f"puton_{_lname(y)}", "slice_apple")
        out[n] = Task(n, recipe, (("in", apple, y), ("attr", apple, SLICED)))
    ec = OBJ["EggCracked"]
    for p in (OBJ["Pan"], OBJ["Pot"]):
        lp = _lname(p)
        n = f"fry_egg_in_{lp}-v000"
        recipe = (f"pickup_{lp}", "puton_stoveburner", "break_egg", "pickup_eggcracked")
        recipe += (f"puton_{lp}", "cookon_stoveburner")
        conds = (("in", ec, p), ("in", p, OBJ["StoveBurner"]), ("attr", ec, COOKED))
        out[n] = Task(n, recipe, conds)
    return out


@functools.cache
def _catalogue() -> dict[str, Task]:
    out = {n: _from_yaml(n, SPEC.tasks[n]) for n in TABLE5}
    goals = {frozenset(t.conditions) for t in out.values()}
    for n, t in _templates().items():
        if frozenset(t.conditions) not in goals:  # e.g. put_bottle_on_countertop = Table 5's
            goals.add(frozenset(t.conditions))
            out[n] = t
    return out


def _core(objs: frozenset[int]) -> set[int]:
    out = set(objs) - _SHARED
    out |= {_FAMILY[o] for o in out if o in _FAMILY}
    return out


@functools.cache
def get_task(name: str) -> Task:
    """The task called ``name`` (see the module docstring); unknown -> NotFoundError."""
    if not isinstance(name, str):
        raise InvalidInputError(f"a kitchen task name must be a string, not {type(name).__name__}")
    cat = _catalogue()
    if name in cat:
        return cat[name]
    if name in _templates():  # a grammar name whose goal a Table 5 task already has
        return _templates()[name]
    if "+" in name:
        parts = [get_task(p) for p in name.split("+")]
        seen: set[int] = set()
        for p in parts:
            core = _core(p.objects)
            if core & seen:
                clash = ", ".join(sorted(SPEC.objects[o] for o in core & seen))
                raise InvalidInputError(f"kitchen task {name!r}: parts share objects ({clash})")
            seen |= core
        recipe = tuple(o for p in parts for o in p.recipe)
        conds = tuple(dict.fromkeys(c for p in parts for c in p.conditions))
        return Task(name, recipe, conds)
    hint = f" ({len(cat)} tasks and their a+b composites: `optlib envs tasks --env kitchen`)"
    m = re.match(r"^([a-z]+)_", name)
    if m:
        near = [n for n in cat if n.startswith(m.group(1))][:3]
        hint = f" (e.g. {', '.join(near)})" if near else hint
    raise NotFoundError(f"unknown kitchen task {name!r}{hint}")


def task_names() -> list[str]:
    """The six Table 5 tasks, then every single-recipe task of the grammar."""
    return list(_catalogue())


def sample_tasks(n: int, rng: np.random.Generator, *, p_composite: float = 0.5) -> list[str]:
    """``n`` task names for retrieval training: single recipes and two-part composites."""
    if n < 0:
        raise InvalidInputError(f"cannot sample {n} tasks")
    names = task_names()
    out: list[str] = []
    while len(out) < n:
        a = names[int(rng.integers(len(names)))]
        if rng.random() < p_composite:
            b = names[int(rng.integers(len(names)))]
            if not (_core(get_task(a).objects) & _core(get_task(b).objects)):
                out.append(f"{a}+{b}")
                continue
        out.append(a)
    return out


def goal_descriptor(task: str) -> np.ndarray:
    """(560,) float32: the 20 x 20 required containment, then the 20 x 8 required attributes."""
    t = get_task(task)
    g = np.zeros(GOAL_DIM, dtype=np.float32)
    for kind, x, y in t.conditions:
        if kind == "in":
            g[x * N_OBJECTS + y] = 1.0
        else:
            g[N_OBJECTS * N_OBJECTS + x * N_WORLD_ATTRS + y] = 1.0
    return g


def run_recipe(task: Task, world: World) -> World | str:
    """The world after the task's recipe (symbolic); a string says which step failed."""
    w = world
    for name in task.recipe:
        nxt = make_option(name).simulate(w)
        if nxt is None:
            return f"recipe step {name} is impossible"
        w = nxt
    return w


# -- planner --------------------------------------------------------------------------------
def _relevant(task: Task, world: World) -> list:
    rel = set(task.objects) | {OBJ["CounterTop"]}
    rel |= {_FAMILY[o] for o in list(rel) if o in _FAMILY}
    if world.held >= 0:
        rel.add(world.held)
    for o in list(rel):  # what blocks a relevant object: the closed microwave, full receptacles
        if OBJ["Microwave"] in world.ancestors(o):
            rel.add(OBJ["Microwave"])
        if o not in SPEC.fixtures and SPEC.capacity[o] > 0:
            rel |= set(world.descendants(o))
    return [o for o in all_options() if o.kind != "goto" and o.objects <= rel]


def plan(task: str, state, *, max_plans: int = 16, max_depth: int = 10) -> list[list[str]]:
    """Option sequences that solve ``task`` from ``state`` (or a World), shortest first.

    A breadth-first search over the symbolic world with the options that touch the task's
    objects; every shortest sequence (up to ``max_plans``), then the task's own recipe if it is
    valid from here and longer.
    """
    t = get_task(task)
    world: World = getattr(state, "world", state)
    if t.satisfied(world):
        return [[]]
    if "+" in t.name and t.name not in _catalogue():
        return _plan_composite(t, world, max_plans, max_depth)
    opts = _relevant(t, world)
    root = world.key()
    depth_of = {root: 0}
    parents: dict[bytes, list[tuple[bytes, str]]] = {root: []}
    frontier = {root: world}
    goals: list[bytes] = []
    for depth in range(1, max_depth + 1):
        nxt: dict[bytes, World] = {}
        for k, w in frontier.items():
            for o in opts:
                w2 = o.simulate(w)
                if w2 is None:
                    continue
                k2 = w2.key()
                if depth_of.get(k2, depth) < depth:
                    continue
                if k2 not in nxt:
                    nxt[k2] = w2
                    depth_of[k2] = depth
                    parents[k2] = []
                parents[k2].append((k, o.name))
        goals = [k for k, w in nxt.items() if t.satisfied(w)]
        if goals or not nxt or len(depth_of) > 200_000:
            break
        frontier = nxt

    def paths(k: bytes) -> list[list[str]]:
        if k == root:
            return [[]]
        out = []
        for pk, name in parents[k]:
            for p in paths(pk):
                out.append([*p, name])
                if len(out) >= max_plans:
                    return out
        return out

    found: list[list[str]] = []
    for g in goals:
        for p in paths(g):
            if p not in found:
                found.append(p)
    found = sorted(found)[:max_plans]
    recipe = list(t.recipe)
    done = run_recipe(t, world)
    if not isinstance(done, str) and t.satisfied(done):
        if recipe in found:
            found.remove(recipe)
            found.insert(0, recipe)
        elif not found or len(recipe) > len(found[0]):
            found.append(recipe)
        else:
            found.insert(0, recipe)
    return found


def _run(seq: list[str], world: World) -> World | None:
    for name in seq:
        world = make_option(name).simulate(world)
        if world is None:
            return None
    return world


def _plan_composite(t: Task, world: World, max_plans: int, max_depth: int) -> list[list[str]]:
    """Parts over disjoint objects: plan them one after the other, in both orders (a joint
    search would enumerate every interleaving of the parts)."""
    parts = t.name.split("+")
    orders = [parts, parts[::-1]] if len(parts) == 2 else [parts]
    found: list[list[str]] = []
    for order in orders:
        seqs, w = [[]], world
        for name in order:
            sub = plan(name, w, max_plans=4, max_depth=max_depth)
            if not sub:
                seqs = []
                break
            seqs = [a + b for a in seqs for b in sub][:max_plans]
            w = _run(sub[0], w)
            if w is None:
                seqs = []
                break
        for seq in seqs:
            done = _run(seq, world)
            if done is not None and t.satisfied(done) and seq not in found:
                found.append(seq)
    found.sort(key=len)
    return found[:max_plans]


# -- initial-state variation (retrieval's task instances) ------------------------------------
VARY_P = 0.6
"""Share of varied kitchens that start part-way along the task (retrieval's instances)."""
_VARY_TRIES = 40


def vary_world(task: Task, world: World, rng: np.random.Generator, p: float = VARY_P) -> World:
    """A kitchen where some of the task is already done, so that which options it needs depends
    on the initial state: with probability ``p``, some steps of the task's recipe (a random
    subsequence, in order: an egg already cracked, a mug already filled, a mug already on the
    table but empty, one part of a composite task finished) have been played out symbolically.

    A draw is kept only if every chosen step works (a last pickup leaves the object held), the task is not
    yet solved, and the rest of the recipe still solves it; else another subsequence is drawn
    (after ``_VARY_TRIES`` failures, or with probability ``1 - p``, ``world`` itself is returned).
    The same generator state gives the same kitchen.
    """
    if p <= 0 or rng.random() >= p:
        return world
    recipe = [make_option(o) for o in task.recipe]
    n = len(recipe)
    for _ in range(_VARY_TRIES):
        q = 0.2 + 0.6 * rng.random()
        keep = rng.random(n) < q
        if not keep.any() or keep.all():
            continue
        w: World | None = world
        for o, k in zip(recipe, keep.tolist(), strict=True):
            if k:
                w = o.simulate(w)
                if w is None:
                    break
        if w is None or task.satisfied(w):
            continue
        rest: World | None = w
        for o, k in zip(recipe, keep.tolist(), strict=True):
            if not k:
                rest = o.simulate(rest)
                if rest is None:
                    break
        if rest is not None and task.satisfied(rest):
            return w
    return world
