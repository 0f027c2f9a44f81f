"""The minigrid planner's option sequences solve instances of every level, with the options
teleporting and playing primitive actions; the options' masks and failures."""

from __future__ import annotations

import pytest

pytest.importorskip("minigrid")

from optlib.envs.minigrid import api  # noqa: E402
from optlib.envs.smdp import SMDPEnv  # noqa: E402

SEEDS = (0, 1, 2)


def _solved(task: str, seed: int, seq: list[str], mode: str) -> tuple[bool, int]:
    smdp = SMDPEnv(api.make_env(task), [api.make_option(n) for n in seq], mode=mode, base=False)
    smdp.reset(seed=seed)
    steps = 0
    for i in range(len(seq)):
        _, _, term, trunc, info = smdp.step(i)
        steps += info["duration"]
        if term or trunc:
            return bool(term and info["success"]), steps
    return False, steps


@pytest.mark.parametrize("task", api.task_names())
def test_the_plan_solves_the_instance_in_both_modes(task):
    env = api.make_env(task)
    for seed in SEEDS:
        env.reset(seed=seed)
        plans = api.plan(task, env.unwrapped.state)
        assert plans, (task, seed)
        assert len(plans[0]) == min(len(p) for p in plans)
        tele, n_tele = _solved(task, seed, plans[0], "teleport")
        prim, n_prim = _solved(task, seed, plans[0], "primitive")
        assert tele and prim, (task, seed, plans[0])
        assert n_tele == n_prim  # a teleport stands for the primitive steps it skips


def test_the_plans_compose_the_levels_subgoals():
    env = api.make_env("UnlockPickup")
    env.reset(seed=0)
    (seq, *_) = api.plan("UnlockPickup", env)
    assert [s.split("_")[0] for s in seq] == ["pick", "open", "drop", "pick"]
    assert seq[0].endswith("_key") and seq[1] == seq[0].replace("pick_up_", "open_")[:-4] + "_door"
    env = api.make_env("BlockedUnlockPickup")
    env.reset(seed=0)
    seq = api.plan("BlockedUnlockPickup", env)[0]
    assert seq[0].endswith("_ball") and seq[1] == "drop" and len(seq) == 6


def test_an_option_that_cannot_start_costs_a_wait():
    env = api.make_env("UnlockPickup")
    env.reset(seed=0)
    state = env.state
    assert not api.make_option("drop").can_start(state)  # nothing held
    t = env.t
    out = env.teleport(api.make_option("drop"))
    assert out.duration == 1 and env.t == t + 1 and not out.terminated
    # the box is behind the locked door: unreachable, the option finds no path
    box = next(n for n in api.plan("UnlockPickup", env)[0] if n.endswith("_box"))
    assert api.make_option(box).can_start(state)
    assert api.make_option(box).path(env) is None
    assert env.teleport(api.make_option(box)).duration == 1
