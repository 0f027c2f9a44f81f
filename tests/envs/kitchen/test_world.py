"""iTHOR's rules in the symbolic world (no geometry)."""

from __future__ import annotations

import numpy as np
import pytest

from optlib.envs.kitchen.spec import ACT, BROKEN, COFFEE, COOKED, OBJ, OPEN, SLICED, SPEC, WATER
from optlib.envs.kitchen.world import World


def A(name):
    return SPEC.actions[ACT[name]]


@pytest.fixture
def world():
    # points 0-5 counter, 6 table, 7 microwave, 8 toaster, 9-10 burners
    owner = np.array(
        [OBJ["CounterTop"]] * 6
        + [OBJ["DiningTable"], OBJ["Microwave"], OBJ["Toaster"]]
        + [OBJ["StoveBurner"]] * 2
    )
    fp = {f: np.flatnonzero(owner == f) for f in SPEC.fixtures}
    w = World(owner, fp)
    for f in SPEC.fixtures:
        w.present[f] = True
    w.place(OBJ["Egg"], OBJ["CounterTop"], 0)
    w.place(OBJ["Mug"], OBJ["CounterTop"], 1)
    w.place(OBJ["Plate"], OBJ["DiningTable"], 6)
    w.place(OBJ["Pan"], OBJ["StoveBurner"], 9)
    w.place(OBJ["Bread"], OBJ["CounterTop"], 2)
    w.attr[OBJ["Mug"], WATER] = 1
    return w


def test_one_held_object_and_failures_change_nothing(world):
    assert world.act(A("PickupEgg")) == ""
    key = world.key()
    why = world.act(A("PickupMug"))
    assert "hand is full" in why and world.key() == key
    assert world.held == OBJ["Egg"] and world.attr[OBJ["Egg"], 0] == 1


def test_compatibility_and_carrying(world):
    world.act(A("PickupMug"))
    assert "does not fit" in world.act(A("PutPan"))
    assert world.act(A("PutPlate")) == ""
    assert world.parent[OBJ["Mug"]] == OBJ["Plate"]
    world.act(A("PickupPlate"))  # carries the mug
    assert world.carried(OBJ["Mug"]) and world.root_point(OBJ["Mug"]) == -1
    c = world.containment()
    assert c[OBJ["Mug"], OBJ["Plate"]] == 1 and c[OBJ["Mug"], OBJ["DiningTable"]] == 0


def test_microwave_open_to_put_closed_to_switch_on_cooks(world):
    world.act(A("BreakEgg"))
    assert not world.present[OBJ["Egg"]] and world.attr[OBJ["Egg"], BROKEN]
    ec = OBJ["EggCracked"]
    assert world.present[ec] and world.parent[ec] == OBJ["CounterTop"] and world.spot[ec] == 0
    world.act(A("PickupEggCracked"))
    assert world.act(A("PutMicrowave")) == "the Microwave is closed"
    world.act(A("OpenMicrowave"))
    assert world.act(A("PutMicrowave")) == ""
    assert "must be closed" in world.act(A("ToggleOnMicrowave"))
    world.act(A("CloseMicrowave"))
    assert "inside the closed Microwave" in world.act(A("PickupEggCracked"))
    assert world.act(A("ToggleOnMicrowave")) == "" and world.attr[ec, COOKED] == 1
    world.act(A("OpenMicrowave"))
    assert not world.microwave_on and world.attr[OBJ["Microwave"], OPEN]


def test_slice_bread_toast_fill_and_stove(world):
    assert world.act(A("SliceBread")) == ""
    bs = OBJ["BreadSliced"]
    assert world.present[bs] and world.attr[OBJ["Bread"], SLICED] and world.attr[bs, SLICED]
    assert "already sliced" in world.act(A("SliceBread")) or "not in the kitchen" in world.act(
        A("SliceBread")
    )
    world.act(A("PickupBreadSliced"))
    assert world.act(A("PutToaster")) == ""
    world.act(A("ToggleOnToaster"))
    assert world.attr[bs, COOKED]
    assert world.act(A("FillMugWithCoffee")) == ""
    assert world.attr[OBJ["Mug"], COFFEE] and not world.attr[OBJ["Mug"], WATER]
    assert "already full" in world.act(A("FillMugWithCoffee"))
    world.act(A("PickupEgg"))
    world.act(A("PutPan"))
    world.act(A("ToggleOnStoveBurner"))
    assert world.attr[OBJ["Egg"], COOKED]


def test_capacity_of_fixture_points(world):
    world.act(A("PickupMug"))
    for p in range(6):
        world.occupant[p] = max(world.occupant[p], 99)
    assert world.act(A("PutCounterTop")) == "no free spot on CounterTop"
