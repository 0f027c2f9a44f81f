"""The Kitchen's constants, loaded once from ``kitchen.yaml`` and checked for consistency.

Everything about objects, attributes, actions and Table 5 lives in the YAML; this module turns
it into index tables (numpy arrays and dicts) that the world, the env and the options share.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from optlib.core.errors import InvalidInputError, NotFoundError

DATA_FILE = Path(__file__).with_name("kitchen.yaml")

# Attribute column indices (the first 8 are world attributes, the next 6 perception bits).
PICKED, COOKED, BROKEN, SLICED, OPEN, COFFEE, WATER, WINE = range(8)
VISIBLE, INTERACT, PITCH_DOWN, PITCH_UP, ANGLE_LEFT, ANGLE_RIGHT = range(8, 14)
N_WORLD_ATTRS = 8
N_ATTRS = 14
LIQUID_COL = {"coffee": COFFEE, "water": WATER, "wine": WINE}


@dataclass(frozen=True)
class Action:
    """One of the 44 primitive actions: ``kind`` is nav/pickup/put/slice/break/toggle_on/..."""

    index: int
    name: str
    kind: str
    target: int
    """Object index the action acts on (-1 for navigation)."""


@dataclass(frozen=True)
class KitchenSpec:
    """The parsed ``kitchen.yaml``."""

    objects: tuple[str, ...]
    attributes: tuple[str, ...]
    index: dict[str, int]
    fixtures: tuple[int, ...]
    pickupable: tuple[int, ...]
    receptacles: tuple[int, ...]
    spawned: dict[int, int]
    """spawned object -> the object it replaces (BreadSliced <- Bread, EggCracked <- Egg)."""
    compatible: np.ndarray
    """(20, 20) bool: ``compatible[x, y]`` when x may be put on/in y."""
    capacity: np.ndarray
    """(20,) int: direct children a movable receptacle holds (0 = not a receptacle)."""
    cooks: dict[int, frozenset[int]]
    sliceable: frozenset[int]
    fillable: frozenset[int]
    actions: tuple[Action, ...]
    action_index: dict[str, int]
    tasks: dict[str, dict[str, Any]]
    layout: dict[str, Any]

    @property
    def n_objects(self) -> int:
        return len(self.objects)

    def obj(self, name: str) -> int:
        """Object index by name (case-insensitive); unknown -> NotFoundError."""
        key = name.lower()
        for i, o in enumerate(self.objects):
            if o.lower() == key:
                return i
        raise NotFoundError(f"unknown kitchen object {name!r} (known: {', '.join(self.objects)})")


def _check_names(names: list[str], known: dict[str, int], where: str) -> None:
    for n in names:
        if n not in known:
            raise InvalidInputError(f"kitchen.yaml: unknown object {n!r} in {where}")


def parse_spec(raw: dict[str, Any]) -> KitchenSpec:
    """Build and validate a :class:`KitchenSpec` from the YAML's mapping."""
    objects = tuple(raw["objects"])
    if len(set(objects)) != len(objects):
        raise InvalidInputError("kitchen.yaml: duplicate object names")
    index = {o: i for i, o in enumerate(objects)}
    n = len(objects)
    attributes = tuple(raw["attributes"])
    if len(attributes) != N_ATTRS:
        raise InvalidInputError(f"kitchen.yaml: {len(attributes)} attributes, expected {N_ATTRS}")
    _check_names(raw["fixtures"], index, "fixtures")
    fixtures = tuple(index[f] for f in raw["fixtures"])
    acts = raw["actions"]
    _check_names(acts["pickup"], index, "actions.pickup")
    _check_names(acts["put"], index, "actions.put")
    pickupable = tuple(index[o] for o in acts["pickup"])
    receptacles = tuple(index[o] for o in acts["put"])
    compatible = np.zeros((n, n), dtype=bool)
    for x, ys in raw["compatible"].items():
        _check_names([x, *ys], index, "compatible")
        for y in ys:
            if index[y] not in receptacles:
                raise InvalidInputError(f"kitchen.yaml: {y!r} is not a receptacle (compatible)")
            compatible[index[x], index[y]] = True
    capacity = np.zeros(n, dtype=np.int64)
    for r, c in raw["capacity"].items():
        _check_names([r], index, "capacity")
        capacity[index[r]] = int(c)
    for r in receptacles:
        if r not in fixtures and capacity[r] <= 0:
            raise InvalidInputError(f"kitchen.yaml: receptacle {objects[r]!r} has no capacity")
    cooks = {}
    for c, xs in raw["cooks"].items():
        _check_names([c, *xs], index, "cooks")
        cooks[index[c]] = frozenset(index[x] for x in xs)
    spawned = {}
    for s, d in raw["spawned"].items():
        _check_names([s, d["from"]], index, "spawned")
        spawned[index[s]] = index[d["from"]]

    actions: list[Action] = []
    for name in acts["navigation"]:
        actions.append(Action(len(actions), name, "nav", -1))
    for o in acts["pickup"]:
        actions.append(Action(len(actions), f"Pickup{o}", "pickup", index[o]))
    for o in acts["put"]:
        actions.append(Action(len(actions), f"Put{o}", "put", index[o]))
    for name, kind, target in acts["other"]:
        _check_names([target], index, f"actions.other {name}")
        actions.append(Action(len(actions), name, kind, index[target]))
    names = [a.name for a in actions]
    if len(set(names)) != len(names):
        raise InvalidInputError("kitchen.yaml: duplicate action names")
    return KitchenSpec(
        objects=objects,
        attributes=attributes,
        index=index,
        fixtures=fixtures,
        pickupable=pickupable,
        receptacles=receptacles,
        spawned=spawned,
        compatible=compatible,
        capacity=capacity,
        cooks=cooks,
        sliceable=frozenset(index[o] for o in raw["sliceable"]),
        fillable=frozenset(index[o] for o in raw["fillable"]),
        actions=tuple(actions),
        action_index={a.name: a.index for a in actions},
        tasks=dict(raw["tasks"]),
        layout=dict(raw["layout"]),
    )


@functools.cache
def load_spec() -> KitchenSpec:
    """The package's Kitchen spec (parsed once)."""
    with DATA_FILE.open() as fh:
        return parse_spec(yaml.safe_load(fh))


SPEC = load_spec()
N_OBJECTS = SPEC.n_objects
N_ACTIONS = len(SPEC.actions)
OBS_DIM = N_OBJECTS * (N_ATTRS + N_OBJECTS)
OBJ = SPEC.index
"""Object name -> row index."""
ACT = SPEC.action_index
"""Action name -> index."""
N_NAV = sum(1 for a in SPEC.actions if a.kind == "nav")
FIXTURE_MASK = np.zeros(N_OBJECTS, dtype=bool)
FIXTURE_MASK[list(SPEC.fixtures)] = True
