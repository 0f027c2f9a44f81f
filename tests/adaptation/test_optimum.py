"""What Table 2's optimum column holds: the options' best sequence and the fastest primitive path."""

from __future__ import annotations

import pytest

from optlib.adaptation.experiments import primitive_optimum, reachable, teleport_optimum
from optlib.core.errors import InvalidInputError


def test_any_policy_can_do_at_least_what_the_options_allow():
    options = teleport_optimum("craftworld", "plank", ["get_wood", "use_workshop0"], episodes=8)
    anything = primitive_optimum("craftworld", "plank", episodes=8)
    assert 0.8 < options <= anything < 1.0


def test_options_that_cannot_finish_the_task_score_nothing():
    assert teleport_optimum("craftworld", "plank", ["get_wood"], episodes=3) == 0.0


def test_the_kitchen_has_no_primitive_search():
    with pytest.raises(InvalidInputError, match="no primitive search"):
        primitive_optimum("kitchen", "put_egg_on_countertop-v000", episodes=1)


@pytest.mark.parametrize(
    ("target", "optimum", "expected"),
    [
        (">=0.92", 0.8965, False),
        (">=0.85", 0.8965, True),
        (">=0.85", None, None),
        ("0.0", 0.9, None),
    ],
)
def test_reachable_compares_a_floor_target_with_the_optimum(target, optimum, expected):
    assert reachable(target, optimum) is expected
