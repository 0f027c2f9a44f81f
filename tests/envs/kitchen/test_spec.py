"""The Kitchen's data file: counts, order, and validation of a bad file."""

from __future__ import annotations

import copy

import pytest
import yaml

from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.envs.kitchen import spec


def test_counts_and_order():
    s = spec.SPEC
    assert s.objects[0] == "Apple" and s.objects[19] == "WineBottle" and len(s.objects) == 20
    assert spec.N_ACTIONS == 44 and spec.OBS_DIM == 680 and spec.N_NAV == 8
    assert [a.index for a in s.actions] == list(range(44))
    assert s.actions[spec.ACT["MoveAhead"]].kind == "nav"
    assert spec.ACT["PickupApple"] == 8 and spec.ACT["FillCupWithCoffee"] == 43


def test_obj_lookup_is_case_insensitive_and_names_unknowns():
    assert spec.SPEC.obj("countertop") == spec.OBJ["CounterTop"]
    with pytest.raises(NotFoundError, match="Spoon"):
        spec.SPEC.obj("Spoon")


def _raw():
    with spec.DATA_FILE.open() as fh:
        return yaml.safe_load(fh)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda r: r["compatible"].update({"Apple": ["Sink"]}), "Sink"),
        (lambda r: r["compatible"].update({"Apple": ["Mug"]}), "not a receptacle"),
        (lambda r: r["objects"].append("Apple"), "duplicate"),
        (lambda r: r["capacity"].pop("Plate"), "no capacity"),
    ],
)
def test_bad_yaml_is_a_clear_error(edit, message):
    raw = copy.deepcopy(_raw())
    edit(raw)
    with pytest.raises(InvalidInputError, match=message):
        spec.parse_spec(raw)
