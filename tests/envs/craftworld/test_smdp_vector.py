"""The batched SMDP layer makes, world by world, the decisions that single SMDP envs make."""

from __future__ import annotations

import numpy as np
import pytest

from optlib.core.errors import InvalidInputError
from optlib.envs.craftworld import api
from optlib.envs.craftworld.cookbook import load_cookbook
from optlib.envs.craftworld.options import build_options
from optlib.envs.craftworld.smdp_vector import CraftWorldSMDPVector, supports
from optlib.envs.smdp import SMDPEnv

ALL = api.option_names()


def _pair(task: str, names: list[str], n: int, seed: int = 0):
    options = [api.make_option(name) for name in names]
    singles = [SMDPEnv(api.make_env(task), options, mode="teleport") for _ in range(n)]
    for i, env in enumerate(singles):
        env.reset(seed=seed + i)
    smdp = api.make_smdp_vector(task, options, num_envs=n, mode="teleport", base=True)
    smdp.reset([seed + i for i in range(n)])
    return singles, smdp


@pytest.mark.parametrize(
    "task,names",
    [
        ("bridge", ALL),  # every option, random choices: many cannot start (waits)
        ("gold", ALL),  # gold behind water: the two-leg walks (bridge first)
        ("gem", ALL),  # gem behind stone: the axe is kept
        ("plank", ["get_wood"]),
    ],
)
@pytest.mark.parametrize("walk", ["each", "jumps", "by size"])
def test_every_decision_matches_the_single_envs(task, names, walk):
    n, decisions = 12, 400
    singles, smdp = _pair(task, names, n)
    # walks one world at a time, all by jump tables, or each by its size (the default)
    smdp.scalar_below = {"each": n + 1, "jumps": 0, "by size": smdp.scalar_below}[walk]
    legs = []
    legs_of = smdp._legs

    def counting(w, k):
        out = legs_of(w, k)
        legs.append(out)
        return out

    smdp._legs = counting
    K = len(names)
    rng = np.random.default_rng(1)
    active = np.ones(n, dtype=bool)
    ended_total = 0
    for _ in range(decisions):
        masks = smdp.option_masks()
        want = np.stack([env.option_mask() for env in singles])
        assert np.array_equal(masks, want)
        # mostly options that can start (so that walks are long), some that cannot
        actions = rng.integers(0, K + 5, size=n)
        pick = rng.random(n) < 0.7
        for i in np.flatnonzero(pick & masks.any(axis=1)):
            actions[i] = rng.choice(np.flatnonzero(masks[i]))
        res = smdp.step(actions, active)
        for i, env in enumerate(singles):
            obs, r, te, tr, info = env.step(int(actions[i]))
            assert np.array_equal(res["obs"][i], obs)
            assert res["reward"][i] == r  # bit for bit
            assert res["env_reward"][i] == info["env_reward"]
            assert res["discount"][i] == info["discount"]
            assert res["duration"][i] == info["duration"]
            assert (res["terminated"][i], res["truncated"][i]) == (te, tr)
            w = smdp.world(i)
            assert np.array_equal(w.grid, env.state.grid)
            assert (w.y, w.x, w.facing, w.t) == (
                env.state.y,
                env.state.x,
                env.state.facing,
                env.state.t,
            )
            assert np.array_equal(w.inv, env.state.inv)
            if te or tr:
                env.reset()
        ended = np.flatnonzero(res["terminated"] | res["truncated"])
        ended_total += len(ended)
        if len(ended):
            smdp.reset_worlds(ended)
    assert ended_total > n  # episodes ended and new ones began from the worlds' own generators
    if task in ("gold", "gem"):
        assert any((leg == 1).any() for leg in legs), "no walk through a pocket's wall"


def test_walks_cut_by_the_clock_match():
    """Options chosen near the time limit are truncated mid-walk, as the single env cuts them."""
    n = 8
    singles, smdp = _pair("bridge", ALL, n, seed=5)
    K = len(ALL)
    for _ in range(96):  # the base network walks UP (into the wall, once there): the clock runs
        res = smdp.step(np.full(n, K + 1), np.ones(n, dtype=bool))
        for env in singles:
            env.step(K + 1)
    cut = 0
    for _ in range(6):
        masks = smdp.option_masks()
        actions = np.array([np.flatnonzero(m)[-1] if m.any() else K for m in masks])
        res = smdp.step(actions, np.ones(n, dtype=bool))
        for i, env in enumerate(singles):
            _, r, te, tr, info = env.step(int(actions[i]))
            assert (res["reward"][i], res["duration"][i], res["truncated"][i]) == (
                r,
                info["duration"],
                tr,
            )
            if te or tr:
                env.reset()
        cut += int(res["truncated"].sum())
        ended = np.flatnonzero(res["terminated"] | res["truncated"])
        if len(ended):
            smdp.reset_worlds(ended)
    assert cut > 0


def test_inactive_worlds_keep_their_state():
    singles, smdp = _pair("plank", ["get_wood"], 4)
    before = [smdp.state_dict(i) for i in range(4)]
    active = np.array([True, False, True, False])
    res = smdp.step(np.array([0, 0, 1, 1]), active)
    assert not res["duration"][~active].any()
    for i in (1, 3):
        after = smdp.state_dict(i)
        assert np.array_equal(after["world"]["grid"], before[i]["world"]["grid"])
        assert after["world"]["t"] == before[i]["world"]["t"] == 0


def test_state_dict_is_the_single_envs_and_loads_into_either():
    singles, smdp = _pair("bridge", ALL, 3)
    rng = np.random.default_rng(0)
    for _ in range(30):
        a = rng.integers(0, len(ALL) + 5, size=3)
        res = smdp.step(a, np.ones(3, dtype=bool))
        for i, env in enumerate(singles):
            _, _, te, tr, _ = env.step(int(a[i]))
            if te or tr:
                env.reset()
        done = np.flatnonzero(res["terminated"] | res["truncated"])
        if len(done):
            smdp.reset_worlds(done)
    for i, env in enumerate(singles):
        mine, theirs = smdp.state_dict(i), env.env.unwrapped.state_dict()
        assert mine.keys() == theirs.keys()
        assert mine["rng"] == theirs["rng"]
        for key, value in theirs["world"].items():
            assert np.array_equal(mine["world"][key], value), key
    # a single env's state into the batched layer, and on: the same decisions
    other = api.make_smdp_vector(
        "bridge", [api.make_option(x) for x in ALL], num_envs=3, mode="teleport", base=True
    )
    other.reset([7, 8, 9])
    for i, env in enumerate(singles):
        other.load_state_dict(i, env.env.unwrapped.state_dict())
    a = np.full(3, len(ALL) + 4)  # USE
    assert np.array_equal(
        other.step(a, np.ones(3, bool))["obs"], smdp.step(a, np.ones(3, bool))["obs"]
    )


def test_only_pre_encoded_options_without_traces_are_batched():
    wood = api.make_option("get_wood")
    assert supports([wood], "teleport")
    assert supports([wood], "primitive")  # its primitive run is its teleport's
    assert not supports([wood], "primitive", traces=True)  # the per-step traces are not made
    kw = dict(num_envs=2, mode="primitive", base=True)
    assert api.make_smdp_vector("plank", [wood], traces=True, **kw) is None
    assert api.make_smdp_vector("plank", [wood], **kw) is not None
    short = build_options(load_cookbook())["get_iron"]  # its own instance, not the shared one
    short.max_steps = 50  # cut before the episode's 100 steps: single envs cut it so
    assert not supports([wood, short], "teleport")
    assert api.make_smdp_vector("plank", [short], num_envs=2, mode="teleport", base=True) is None

    class Learnt(type(wood).__mro__[-2]):  # an Option that is not a CraftOption
        name = "learnt"

        def can_start(self, state):
            return True

        def policy(self, state):
            return 0

        def should_stop(self, state):
            return True

    assert not supports([wood, Learnt()], "teleport")
    with pytest.raises(InvalidInputError, match="pre-encoded"):
        CraftWorldSMDPVector(2, "plank", [Learnt()])


def test_bad_actions_are_refused():
    _, smdp = _pair("plank", ["get_wood"], 2)
    with pytest.raises(InvalidInputError, match="out of range"):
        smdp.step(np.array([0, 6]), np.ones(2, dtype=bool))
    with pytest.raises(InvalidInputError, match="2 integers"):
        smdp.step(np.array([0, 1, 2]), np.ones(2, dtype=bool))
