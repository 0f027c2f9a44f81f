"""What Table 2's optimum column holds (oracle figures): the options' best sequence's R_av, and
the fastest primitive path; and how a row's figures meet its target."""

from __future__ import annotations

import pytest

from optlib.adaptation.experiments import meets, primitive_optimum, teleport_optima
from optlib.core.errors import InvalidInputError


def test_the_options_best_sequence_and_the_fastest_path():
    options = teleport_optima("craftworld", "plank", ("get_wood", "use_workshop0"), episodes=8)[
        "rav"
    ]
    prim = primitive_optimum("craftworld", "plank", episodes=8)
    # R_av of the options' sequence: gamma**(d - 1) for the crafting option's length d
    assert 0.9 < options < 1.0
    # with a base network the last decision is one primitive step: the +1 arrives undiscounted
    assert prim["rav"] == 1.0 and 5 <= prim["shortest_steps"] <= 30


def test_the_best_return_pays_for_the_walk_that_r_av_rewards():
    """R_av pays only the last option's length, the learner's return the whole clock: the
    sequence with the best return is the shortest in all, and its R_av is at most the best."""
    got = teleport_optima("craftworld", "plank", ("get_wood", "use_workshop0"), episodes=8)
    assert 0.9 < got["return_rav_low"] <= got["return_rav"] <= got["rav"]
    assert 0.0 < got["return"] < got["return_rav"]  # discounted over the wood's walk too
    # by hand on one world: the planner's order is the return's best; gamma**(d - 1) per option
    from optlib.envs.catalog import family
    from optlib.envs.smdp import SMDPEnv

    api = family("craftworld")
    opts = [api.make_option(n) for n in ("get_wood", "use_workshop0")]
    smdp = SMDPEnv(api.make_env("plank"), opts, mode="teleport", base=False)
    smdp.reset(seed=123_456)
    _, r1, _, _, i1 = smdp.step(0)
    _, r2, te, _, i2 = smdp.step(1)
    assert te and r1 == 0.0 and r2 == pytest.approx(0.99 ** (i2["duration"] - 1))
    one = teleport_optima("craftworld", "plank", ("get_wood", "use_workshop0"), episodes=1)
    assert one["return"] == pytest.approx(0.99 ** i1["duration"] * r2)
    assert one["return_rav"] == pytest.approx(r2)


def test_options_that_cannot_finish_the_task_score_nothing():
    assert teleport_optima("craftworld", "plank", ("get_wood",), episodes=3)["rav"] == 0.0


def test_the_kitchen_has_no_primitive_search():
    with pytest.raises(InvalidInputError, match="no primitive search"):
        primitive_optimum("kitchen", "put_egg_on_countertop-v000", episodes=1)


@pytest.mark.parametrize(
    ("target", "ours", "optimum", "expected"),
    [
        ("optimum-0.01", {"rav": 0.935}, 0.9406, True),
        ("optimum-0.01", {"rav": 0.925}, 0.9406, False),
        ("base", {"rav": 0.96, "success": 0.98, "steps_ratio": 1.10}, 1.0, True),
        ("base", {"rav": 0.96, "success": 0.98, "steps_ratio": 1.30}, 1.0, False),
        ("base", {"rav": 0.90, "success": 0.98, "steps_ratio": 1.10}, 1.0, False),
        ("0.0", {"rav": 0.0, "success": 0.0}, 0.0, True),
        ("0.0", {"rav": 0.01, "success": 0.01}, 0.0, False),
        ("", {"rav": 0.5}, None, None),
    ],
)
def test_a_rows_figures_meet_its_target(target, ours, optimum, expected):
    assert meets(target, ours, optimum) is expected


def test_the_base_rows_best_return_band():
    """With a base network every best-return policy walks a fastest path; R_av then ranges from
    1 (the base network's own last step) down to the latest handover to an option that a
    fastest path allows, ``gamma**(d - 1)`` for the longest such run (by hand per world)."""
    from optlib.adaptation.experiments import base_return_band
    from optlib.envs.catalog import family

    band = base_return_band("craftworld", "bridge", ("get_wood", "use_workshop2"), episodes=4)
    api = family("craftworld")
    env = api.make_env("bridge")
    by_hand = []
    for ep in range(4):
        env.reset(seed=123_456 + ep)
        _, legs = api.finishing_legs(env, ["get_wood", "use_workshop2"])
        by_hand.append(0.99 ** (max(legs) - 1))
    assert band["return_rav"] == 1.0
    assert band["return_rav_low"] == pytest.approx(sum(by_hand) / 4) and by_hand[0] < 1.0
    # no option of plank [wood] + base can craft the plank: the last step is the base network's
    assert base_return_band("craftworld", "plank", ("get_wood",), episodes=4)["return_rav_low"] == 1
