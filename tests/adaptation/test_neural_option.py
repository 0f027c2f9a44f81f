"""A sampling annexed option in primitive mode: the SMDP layer records the probability it gave
each action it played (off-policy learning's behaviour probabilities), from the same draw."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from optlib.adaptation.conditions import Condition
from optlib.adaptation.networks import actor, numpy_state_dict
from optlib.adaptation.neural_option import NeuralOption
from optlib.envs.catalog import family
from optlib.envs.smdp import SMDPEnv


def _wanderer(obs_dim: int, n_actions: int, *, greedy: bool) -> NeuralOption:
    torch.manual_seed(0)
    always = Condition.from_spec({"type": "conjunction", "literals": []})
    never = Condition.from_spec({"type": "conjunction", "literals": [{"dim": 0, "value": 7}]})
    opt = NeuralOption(
        "wander", numpy_state_dict(actor(obs_dim, n_actions)), initiation=always,
        termination=never, greedy=greedy, seed=1,
    )  # fmt: skip
    opt.max_steps = 6
    return opt


@pytest.mark.parametrize("greedy", [False, True])
def test_primitive_mode_records_the_options_probability_of_each_action(greedy):
    env = family("craftworld").make_env("plank")
    env.reset(seed=3)
    n = int(env.action_space.n)
    opt = _wanderer(env.observation_space.shape[0], n, greedy=greedy)
    smdp = SMDPEnv(env, [opt], mode="primitive", base=True)
    *_, info = smdp.step(0)
    acts, obs, probs = info["trace_actions"], info["trace_obs"], info["trace_probs"]
    assert len(acts) == len(probs) == len(obs) == 6
    for a, o, mu in zip(acts, obs, probs, strict=True):
        p = opt.action_probs(SimpleNamespace(obs=o), n)
        assert mu == pytest.approx(float(p[a]), rel=1e-5)
    if greedy:
        assert probs == [1.0] * 6
    else:
        assert all(0 < mu < 1 for mu in probs)


def test_policy_and_act_draw_the_same_actions():
    a, b = _wanderer(4, 5, greedy=False), _wanderer(4, 5, greedy=False)
    state = SimpleNamespace(obs=np.zeros(4, np.float32))
    assert [a.policy(state) for _ in range(20)] == [b.act(state)[0] for _ in range(20)]


def test_weights_that_overflow_are_one_line_not_a_nan_traceback():
    # before: finite weights scaled by 1e38 imported fine, then training raised numpy's
    # "Probabilities contain NaN" from deep in the collector
    from optlib.core.errors import InvalidInputError

    opt = _wanderer(4, 5, greedy=False)
    (w1, b1), (w2, b2) = opt.layers[1:]  # finite: hidden units at 1, output rows at 3e38
    opt.layers[1:] = [(w1, np.full_like(b1, 50.0)), (np.full_like(w2, 3e38), b2)]
    with (
        np.errstate(over="ignore"),
        pytest.raises(InvalidInputError, match="'wander' gives logits that are not finite"),
    ):
        opt.policy(SimpleNamespace(obs=np.ones(4, np.float32)))
