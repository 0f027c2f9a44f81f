"""The SMDP layer over CraftWorld: action slots, discounting, the base network's slot."""

from __future__ import annotations

import pytest

from optlib.core.errors import InvalidInputError
from optlib.envs.craftworld import api
from optlib.envs.options import Option
from optlib.envs.smdp import SMDPEnv


def _smdp(mode="teleport", base=True, names=("get_wood", "use_workshop0")):
    env = api.make_env("plank")
    smdp = SMDPEnv(env, [api.make_option(n) for n in names], mode=mode, base=base)
    smdp.reset(seed=0)
    return env, smdp


def test_action_space_counts_options_and_primitives():
    _, smdp = _smdp()
    assert smdp.action_space.n == 2 + 5
    _, smdp = _smdp(base=False)
    assert smdp.action_space.n == 2


def test_option_step_reports_duration_and_discount():
    env, smdp = _smdp()
    _, r, term, _, info = smdp.step(0)
    assert info["choice"] == "get_wood" and info["duration"] == env.state.t > 0
    assert info["picked"] == "wood" and not info["goal_reached"]
    assert info["discount"] == pytest.approx(0.99 ** info["duration"])
    _, r, term, _, info = smdp.step(1)
    assert term and info["env_reward"] == pytest.approx(1.0)  # +1, whatever the clock
    assert info["goal_reached"] and info["picked"] is None
    # the reward the SMDP learner sees is discounted inside the option
    assert r == pytest.approx(0.99 ** (info["duration"] - 1) * info["env_reward"])


def test_base_slot_plays_one_primitive():
    env, smdp = _smdp()
    y, x = env.state.y, env.state.x
    _, _, _, _, info = smdp.step(2 + 1)  # base: UP
    assert info["choice"] == "base" and info["duration"] == 1 and env.state.facing == 1
    assert env.state.t == 1 and (env.state.y, env.state.x) in ((y, x), (y - 1, x))


def test_bad_smdp_input():
    env = api.make_env("plank")
    with pytest.raises(InvalidInputError, match="option mode"):
        SMDPEnv(env, [], mode="warp")
    with pytest.raises(InvalidInputError, match="at least one option"):
        SMDPEnv(env, [], base=False)
    _, smdp = _smdp()
    with pytest.raises(InvalidInputError, match="out of range"):
        smdp.step(99)


class _OffTheEnd(Option):
    """An option (as a plugin might write one) that chooses an action the env does not have."""

    name = "off_the_end"
    action = 999

    def can_start(self, state):
        return True

    def policy(self, state):
        return self.action

    def should_stop(self, state):
        return False


def test_an_option_choosing_an_action_outside_the_env_is_named():
    from optlib.envs.kitchen import api as kitchen

    env = kitchen.make_env()
    smdp = SMDPEnv(env, [_OffTheEnd()], mode="primitive", base=False)
    smdp.reset(seed=0)
    with pytest.raises(InvalidInputError, match="'off_the_end' chose primitive action 999"):
        smdp.step(0)
    for odd in (2.7, None, "flip", True):  # before: int() truncated 2.7, the rest raised raw
        opt = _OffTheEnd()
        opt.action = odd
        smdp = SMDPEnv(env, [opt], mode="primitive", base=False)
        smdp.reset(seed=0)
        with pytest.raises(InvalidInputError, match="not an integer action"):
            smdp.step(0)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda out: setattr(out, "duration", 0), r"teleport\('get_wood'\) gave duration 0"),
        (lambda out: setattr(out, "duration", 2.5), "gave duration 2.5, not a whole number"),
        (lambda out: setattr(out, "reward", float("nan")), "gave reward nan, not a finite"),
        (lambda out: setattr(out, "discounted_reward", None), "discounted_reward None"),
    ],
)
def test_a_teleport_that_breaks_the_outcome_contract_is_named(monkeypatch, edit, match):
    """A plugin env's teleport with a duration of 0 or a NaN reward would corrupt every return
    after it without a sound; the SMDP layer names the env and the call instead."""
    env, smdp = _smdp()
    inner = env.unwrapped
    real = inner.teleport

    def broken(option):
        out = real(option)
        edit(out)
        return out

    monkeypatch.setattr(inner, "teleport", broken)
    with pytest.raises(InvalidInputError, match=match) as err:
        smdp.step(0)
    assert "CraftWorldEnv.teleport" in str(err.value)


class _Never(_OffTheEnd):
    name = "never"

    def can_start(self, state):
        return False


def test_a_wait_that_is_not_an_outcome_is_named(monkeypatch):
    env = api.make_env("plank")
    smdp = SMDPEnv(env, [_Never()], base=False)
    smdp.reset(seed=0)
    monkeypatch.setattr(env.unwrapped, "wait", lambda: (None, 0.0))
    # an option that cannot start costs a step of waiting
    with pytest.raises(InvalidInputError, match=r"Env.wait\(\) gave tuple, not a StepOutcome"):
        smdp.step(0)
