"""The CraftWorld cookbook: kinds, recipes and world rules, loaded (and checked) from YAML.

Nothing about CraftWorld's kinds or recipes is written in Python: the env, its options and the
planner are all built from a :class:`Cookbook`. ``load_cookbook()`` reads the package's
``cookbook.yaml``; ``load_cookbook(path)`` reads another file (tests feed it broken ones).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from optlib.core.errors import InvalidInputError

DEFAULT_PATH = Path(__file__).with_name("cookbook.yaml")


@dataclass(frozen=True)
class Recipe:
    """One way to craft ``item``: hold ``use`` (kind index -> count) and USE workshop ``at``."""

    item: int
    at: int
    use: tuple[tuple[int, int], ...]
    order: int
    """Position in the file (ties between equally specific recipes go to the earlier one)."""

    @property
    def n_ingredients(self) -> int:
        return sum(c for _, c in self.use)


@dataclass(frozen=True)
class Obstacle:
    kind: int
    tool: int
    consumed: bool


@dataclass(eq=False)  # identity hash: cookbooks key the task and plan caches
class Cookbook:
    """Kinds (indices into ``kinds``), recipes and the world's roles, as read from one file."""

    path: str
    kinds: list[str]
    environment: list[int]
    primitives: list[int]
    crafted: list[int]
    recipes: dict[int, list[Recipe]]
    """item -> its alternatives, in file order."""
    boundary: int
    workshops: list[int]
    obstacles: dict[int, Obstacle]
    """obstacle kind -> how it is removed."""
    guarded: dict[int, int]
    """primitive -> the obstacle kind that walls it in."""
    at_workshop: dict[int, list[Recipe]] = field(default_factory=dict)
    """workshop -> its recipes, most specific first (the crafting rule's order)."""
    index: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.index = {name: i for i, name in enumerate(self.kinds)}
        for w in self.workshops:
            rs = [r for alts in self.recipes.values() for r in alts if r.at == w]
            self.at_workshop[w] = sorted(rs, key=lambda r: (-r.n_ingredients, r.order))

    @property
    def n_kinds(self) -> int:
        return len(self.kinds)

    def kind(self, name: str) -> int:
        """The index of kind ``name``; unknown names raise :class:`InvalidInputError`."""
        try:
            return self.index[name]
        except KeyError:
            raise InvalidInputError(f"unknown CraftWorld kind {name!r}") from None

    def craft(self, workshop: int, inventory) -> Recipe | None:
        """The recipe one USE at ``workshop`` crafts with ``inventory`` (counts), or None."""
        for r in self.at_workshop.get(workshop, ()):
            if all(inventory[k] >= c for k, c in r.use):
                return r
        return None

    def tool_of(self, primitive: int) -> Obstacle | None:
        """The obstacle that guards ``primitive`` (None if it lies in the open)."""
        obstacle = self.guarded.get(primitive)
        return None if obstacle is None else self.obstacles[obstacle]

    @functools.cached_property
    def goals(self) -> list[int]:
        """Every task goal: each crafted item, then each guarded primitive (gold, gem)."""
        return list(self.crafted) + [p for p in self.primitives if p in self.guarded]

    def needs(self, item: int) -> frozenset[int]:
        """Primitives some way of making ``item`` uses, including tools that unlock guards."""
        return self._needs(item, frozenset())

    def _needs(self, item: int, seen: frozenset[int]) -> frozenset[int]:
        if item in seen:  # a recipe cycle: nothing new along this branch
            return frozenset()
        seen = seen | {item}
        if item in self.recipes:
            out: set[int] = set()
            for r in self.recipes[item]:
                for k, _ in r.use:
                    out |= self._needs(k, seen)
            return frozenset(out)
        out = {item}
        guard = self.tool_of(item)
        if guard is not None:
            out |= self._needs(guard.tool, seen)
        return frozenset(out)

    def tree(self, item: int) -> frozenset[int]:
        """Every kind (items, tools, workshops) that some way of making ``item`` involves."""
        out: set[int] = set()
        stack = [item]
        while stack:
            k = stack.pop()
            if k in out:
                continue
            out.add(k)
            for r in self.recipes.get(k, ()):
                out.add(r.at)
                stack.extend(i for i, _ in r.use)
            guard = self.tool_of(k)
            if guard is not None:
                stack.append(guard.tool)
        return frozenset(out)


def _names(data: dict, key: str, where: str) -> list[str]:
    value = data.get(key)
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise InvalidInputError(f"cookbook {where}: {key!r} must be a list of kind names")
    return value


@functools.cache
def _load_default() -> Cookbook:
    return _parse(DEFAULT_PATH)


def load_cookbook(path: str | Path | None = None) -> Cookbook:
    """Read and check a cookbook (the package's own when ``path`` is None).

    Raises :class:`InvalidInputError` naming the problem: a missing section, a duplicate kind,
    a recipe with an unknown ingredient or workshop, or two recipes with the same
    (ingredients, workshop) pair (one USE must craft exactly one thing).
    """
    if path is None:
        return _load_default()
    return _parse(Path(path))


def _parse(path: Path) -> Cookbook:
    where = str(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise InvalidInputError(f"cannot read cookbook {where}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise InvalidInputError(f"cookbook {where} is not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise InvalidInputError(f"cookbook {where}: expected a mapping at the top level")
    env_names = _names(data, "environment", where)
    prim_names = _names(data, "primitives", where)
    recipes_raw = data.get("recipes")
    if not isinstance(recipes_raw, dict) or not recipes_raw:
        raise InvalidInputError(f"cookbook {where}: 'recipes' must be a non-empty mapping")
    kinds = env_names + prim_names + [str(k) for k in recipes_raw]
    seen: set[str] = set()
    for k in kinds:
        if k in seen:
            raise InvalidInputError(f"cookbook {where}: kind {k!r} is listed twice")
        seen.add(k)
    if len(kinds) > 64:  # the observation is built from one 64-bit mask per cell
        raise InvalidInputError(f"cookbook {where}: {len(kinds)} kinds, at most 64 are supported")
    index = {k: i for i, k in enumerate(kinds)}

    def kind(name: object, what: str) -> int:
        if not isinstance(name, str) or name not in index:
            raise InvalidInputError(f"cookbook {where}: {what} {name!r} is not a known kind")
        return index[name]

    world = data.get("world")
    if not isinstance(world, dict):
        raise InvalidInputError(f"cookbook {where}: missing the 'world' section")
    boundary = kind(world.get("boundary"), "boundary")
    workshops = [kind(w, "workshop") for w in _names(world, "workshops", where)]
    env_set = {index[k] for k in env_names}
    prim_set = {index[k] for k in prim_names}
    for w in [boundary, *workshops]:
        if w not in env_set:
            raise InvalidInputError(f"cookbook {where}: {kinds[w]!r} must be an environment kind")
    obstacles: dict[int, Obstacle] = {}
    for name, spec in (world.get("obstacles") or {}).items():
        o = kind(name, "obstacle")
        if o not in env_set or not isinstance(spec, dict):
            raise InvalidInputError(f"cookbook {where}: obstacle {name!r} is malformed")
        obstacles[o] = Obstacle(o, kind(spec.get("tool"), "tool"), bool(spec.get("consumed")))
    guarded: dict[int, int] = {}
    for name, obstacle in (world.get("guarded") or {}).items():
        p, o = kind(name, "guarded primitive"), kind(obstacle, "guard")
        if p not in prim_set or o not in obstacles:
            raise InvalidInputError(
                f"cookbook {where}: guarded {name!r} must be a primitive behind an obstacle"
            )
        guarded[p] = o
    if len(guarded) > 4:  # each pocket takes a corner of the grid
        raise InvalidInputError(f"cookbook {where}: at most 4 guarded primitives (one a corner)")

    recipes: dict[int, list[Recipe]] = {}
    pairs: dict[tuple[frozenset, int], str] = {}
    order = 0
    for item_name, alts in recipes_raw.items():
        item = index[str(item_name)]
        if not isinstance(alts, list) or not alts:
            raise InvalidInputError(f"cookbook {where}: recipe {item_name!r} has no alternatives")
        recipes[item] = []
        for alt in alts:
            if not isinstance(alt, dict) or not isinstance(alt.get("use"), dict):
                raise InvalidInputError(f"cookbook {where}: recipe {item_name!r} is malformed")
            at = kind(alt.get("at"), f"workshop of recipe {item_name!r}")
            if at not in workshops:
                raise InvalidInputError(
                    f"cookbook {where}: recipe {item_name!r} is made at {kinds[at]!r}, "
                    "which is not a workshop"
                )
            use: list[tuple[int, int]] = []
            for ing, count in alt["use"].items():
                if not isinstance(ing, str) or ing not in index or index[ing] in env_set:
                    raise InvalidInputError(
                        f"cookbook {where}: recipe {item_name!r} uses unknown ingredient {ing!r}"
                    )
                if not isinstance(count, int) or count < 1:
                    raise InvalidInputError(
                        f"cookbook {where}: recipe {item_name!r} needs a positive count of {ing!r}"
                    )
                use.append((index[ing], count))
            key = (frozenset(use), at)
            if key in pairs:
                ings = "+".join(kinds[k] for k, _ in use)
                raise InvalidInputError(
                    f"cookbook {where}: duplicate recipe ({ings} at {kinds[at]}) for "
                    f"{pairs[key]!r} and {item_name!r}"
                )
            pairs[key] = str(item_name)
            recipes[item].append(Recipe(item, at, tuple(use), order))
            order += 1
    return Cookbook(
        path=where,
        kinds=kinds,
        environment=[index[k] for k in env_names],
        primitives=[index[k] for k in prim_names],
        crafted=[index[str(k)] for k in recipes_raw],
        recipes=recipes,
        boundary=boundary,
        workshops=workshops,
        obstacles=obstacles,
        guarded=guarded,
    )
