"""The 42 options: names, specs, and the Table 5 recipes solved in both modes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from optlib.core.errors import NotFoundError
from optlib.envs.kitchen import api
from optlib.envs.kitchen.env import KitchenEnv
from optlib.envs.kitchen.spec import OBJ
from optlib.envs.kitchen.tasks import TABLE5, get_task
from optlib.envs.smdp import SMDPEnv


def test_names_and_specs():
    names = api.option_names()
    assert len(names) == 42 == len(set(names))
    for n in (
        "pickup_bottle",
        "puton_countertop",
        "break_egg",
        "cookon_microwave",
        "fill_mug_with_coffee",
        "slice_bread",
        "open_microwave",
        "pickup_eggcracked",
    ):
        assert n in names
    specs = api.option_specs()
    assert [s["name"] for s in specs] == names
    for s in specs:
        assert s["kind"] == "scripted" and s["action_space"] == {"type": "Discrete", "n": 44}
        assert s["abstraction"] == "none" and s["abstraction_params"] == {}
        json.dumps(s)
    with pytest.raises(NotFoundError, match="pickup_spoon"):
        api.make_option("pickup_spoon")


def _solve(task, seed, mode):
    env = KitchenEnv(task)
    env.reset(seed=seed)
    recipe = get_task(task).recipe
    smdp = SMDPEnv(env, [api.make_option(n) for n in recipe], mode=mode, base=False)
    steps, trace = 0, []
    for i in range(len(recipe)):
        _, r, term, trunc, info = smdp.step(i)
        assert not info["option_failed"], (task, recipe[i])
        steps += info["duration"]
        trace += info.get("trace_actions", [])
        if term:
            break
    return term, steps, env.world.key(), trace, r


@pytest.mark.parametrize("task", TABLE5)
def test_table5_recipes_in_both_modes(task):
    for seed in (0, 1):
        t_term, t_steps, t_world, _, r = _solve(task, seed, "teleport")
        assert t_term and r == pytest.approx(0.998) and t_steps == len(get_task(task).recipe)
        p_term, p_steps, p_world, trace, _ = _solve(task, seed, "primitive")
        assert p_term and p_steps == len(trace) >= t_steps
        assert p_world == t_world  # same symbolic world afterwards


def test_primitive_policy_is_a_function_of_state():
    env = KitchenEnv("put_egg_on_plate-v000")
    env.reset(seed=3)
    o = api.make_option("pickup_egg")
    p = o.action_probs(env.state, 44)
    assert p.sum() == 1.0 and p[o.policy(env.state)] == 1.0
    assert o.policy(env.state) == o.policy(env.state)


def test_can_start_and_goto():
    env = KitchenEnv("put_egg_on_plate-v000")
    env.reset(seed=0)
    assert not api.make_option("puton_countertop").can_start(env.state)  # nothing held
    out = env.teleport("puton_countertop")
    assert out.info["action_ok"] is False and out.duration == 1
    goto = api.make_option("goto_microwave")
    if goto.can_start(env.state):
        env.teleport(goto)
    assert env.target_interactable(OBJ["Microwave"])
    smdp = SMDPEnv(env, [api.make_option("goto_toaster")], mode="primitive", base=False)
    env.relocate_agent(np.random.default_rng(1))
    if api.make_option("goto_toaster").can_start(env.state):
        smdp.step(0)
    assert env.target_interactable(OBJ["Toaster"])


def test_random_smdp_steps_in_both_modes():
    """Any option or primitive, any time: no exception, and an option that may start finishes
    its acts (can_start is exact about the world; the geometry always has a way)."""
    opts = [api.make_option(n) for n in api.option_names()]
    names = api.task_names()
    for seed in range(6):
        for mode in ("teleport", "primitive"):
            env = KitchenEnv(names[seed * 7])
            smdp = SMDPEnv(env, opts, mode=mode, base=True)
            smdp.reset(seed=seed)
            rng = np.random.default_rng(seed)
            for _ in range(40):
                a = int(rng.integers(smdp.action_space.n))
                obs, _, term, trunc, info = smdp.step(a)
                assert env.observation_space.contains(obs)
                if a < len(opts) and not info["option_failed"]:
                    assert info["action_ok"], (opts[a].name, info["failure"])
                if term or trunc:
                    smdp.reset()
