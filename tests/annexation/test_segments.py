"""Initiation, termination and effects learned from recorded base-network segments."""

from __future__ import annotations

import numpy as np
import pytest

from optlib.adaptation.networks import actor
from optlib.annexation.errors import DuplicateOptionError
from optlib.annexation.segments import (
    Condition,
    Segments,
    SplitError,
    effect_mask,
    feature_names,
    learn_subtasks,
)
from optlib.core.errors import InvalidInputError


def _learn(segs: dict) -> object:
    s = Segments.from_arrays(segs)
    names = feature_names("craftworld", s.obs_dim)
    return learn_subtasks(s, mask=effect_mask("craftworld", s.obs_dim, names), names=names)


def test_plank_segments_give_the_crafting_effect(plank_actor, imitation):
    split = _learn(imitation.demonstration(plank_actor, "plank", ["get_wood"])[0])
    assert len(split.subtasks) == 1
    sub = split.subtasks[0]
    assert sub.effect_text() == "inventory.wood 1->0, inventory.plank 0->1"
    assert sub.initiation.text() == "inventory.wood=1 and inventory.plank=0"
    assert sub.termination.text() == "inventory.plank=1"
    assert sub.slug() == "make_plank"
    # evaluated as classifiers on held-out segments (starts vs ends)
    assert sub.termination.metrics["evaluated_on"] == "held-out"
    assert sub.termination.metrics["accuracy"] == 1.0
    assert sub.initiation.metrics["recall"] == 1.0
    assert 10 <= sub.max_steps <= 100


def test_untrained_base_network_is_refused(imitation):
    import torch

    torch.manual_seed(0)
    net = actor(2091, 5, 64)  # a fresh policy: its segments achieve nothing consistent
    with pytest.raises(SplitError, match="no consistent subtask"):
        _learn(imitation.demonstration(net, "plank", ["get_wood"], episodes=20)[0])


def test_condition_spec_round_trip_and_bad_input():
    names = feature_names("craftworld", 2091)
    cond = Condition.from_spec(
        {"type": "conjunction", "literals": [{"dim": 2090, "value": 1, "name": names[2090]}]}
    )
    again = Condition.from_spec(cond.to_spec(), obs_dim=2091)
    obs = np.zeros(2091)
    assert not again.holds(obs)
    obs[2090] = 1
    assert again.holds(obs) and again.holds_batch(obs[None])[0]
    with pytest.raises(InvalidInputError, match="outside obs_dim"):
        Condition.from_spec(cond.to_spec(), obs_dim=100)
    with pytest.raises(InvalidInputError, match="conjunction"):
        Condition.from_spec({"type": "reachable"})
    with pytest.raises(InvalidInputError, match="matching"):
        Segments(np.zeros((3, 4)), np.zeros((2, 4)), np.zeros(3))


def test_landing_names_one_name_one_behaviour():
    from optlib.annexation.segments import landing_names

    taken = {"make_plank"}
    # two subtasks of one run with the same effect slug, and one already in the library
    assert landing_names(
        ["make_bridge", "make_bridge", "make_plank"], None, taken.__contains__
    ) == [
        "make_bridge",
        "make_bridge_2",
        "make_plank_2",
    ]
    assert landing_names(["make_a", "clear_b"], "skill", taken.__contains__) == [
        "skill_1",
        "skill_2",
    ]
    assert landing_names(["make_a"], "skill", taken.__contains__) == ["skill"]
    # a given name the library has: refused (it would become a version of that option)
    with pytest.raises(DuplicateOptionError, match="'make_plank' is taken"):
        landing_names(["make_a"], "make_plank", taken.__contains__)
    assert landing_names(["make_a"], "make_plank", taken.__contains__, force=True) == ["make_plank"]
    assert landing_names([], None, taken.__contains__) == []


def test_effect_masks_are_the_families_rules():
    # CraftWorld: the inventory only; Kitchen: the 8 changeable attributes and containment
    craft = effect_mask("craftworld", 2091)
    assert craft.sum() == 41 and craft[-41:].all()
    kitchen = effect_mask("kitchen", 680).reshape(20, 34)
    assert kitchen[:, :8].all() and kitchen[:, 14:].all() and not kitchen[:, 8:14].any()
    # an abstracted, named observation: the view's features are never an effect
    names = ["Mug.isPickedUp", "Mug.visible", "held.isFilled", "Mug.pitchUp", "obs[4]"]
    assert effect_mask("kitchen", 5, names).tolist() == [True, False, True, False, True]


def test_slug_of_an_unnamed_feature_keeps_its_index_readable():
    from optlib.annexation.segments import Subtask

    def slug(names, effect):
        return Subtask(effect, None, None, np.arange(1), 10, names=names).slug()

    assert slug([f"obs[{i}]" for i in range(8)], [(6, 0, 1)]) == "make_obs_6"
    assert slug([], [(3, 1, 0)]) == "clear_f3"
    assert slug(["carrying.type=key"] * 4, [(2, 0, 1)]) == "make_type_key"


def test_a_frequent_change_that_is_no_whole_effect_is_said_so():
    # 20 segments all make feature 0; features 1-10 each come with it in 18 (0.9, so part of
    # the effect), but each segment lacks one of them: none makes the whole effect (before:
    # "no change is shared by 5 of them (the most common by 20)")
    start = np.zeros((20, 11), dtype=np.float32)
    end = np.ones((20, 11), dtype=np.float32)
    for k in range(10):
        end[2 * k : 2 * k + 2, 1 + k] = 0
    segs = Segments.from_arrays({"start_obs": start, "end_obs": end, "lengths": np.full(20, 4)})
    with pytest.raises(SplitError, match=r"shared by 20 of them, but as one whole effect by 0"):
        learn_subtasks(segs)
