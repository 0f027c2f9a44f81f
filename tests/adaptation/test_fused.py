"""The flat A2C's fused update (numpy, no autograd) is the autograd update, to float rounding."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from optlib.adaptation.config import for_env
from optlib.adaptation.optim import current_square_avg
from optlib.adaptation.trainer import Trainer


def flat(fused: bool, **kw) -> Trainer:
    base = dict(
        task="plank",
        options=[],
        base=True,
        base_reward="true",
        total_steps=3000,
        log_every=3000,
        checkpoint_every=0,
        eval_episodes=0,
        base_ent_coef=0.05,
        seed=1,
    )
    base.update(kw)
    return Trainer(for_env("craftworld", **base), fused=fused)


def params(t: Trainer) -> list[np.ndarray]:
    nets = (t.agent.base_actor, t.agent.base_critic)
    return [p.detach().numpy().copy() for net in nets for p in net.parameters()]


def eager_zero_step(t: Trainer) -> None:
    """One eager step of the base optimizer with zero gradients (only the averages decay)."""
    for p in t.agent.base_opt.param_groups[0]["params"]:
        p.grad = torch.zeros_like(p)
    t.agent.base_opt.step()


def assert_same_optimizer_state(a: Trainer, b: Trainer, steps: int) -> None:
    """The autograd agent ``a`` and the fused ``b`` hold the same RMSprop state (``b``'s lazy
    column decay applied) after ``steps`` steps."""
    oa, ob = a.agent.base_opt.state_dict()["state"], b.agent.base_opt.state_dict()["state"]
    alpha = a.agent.base_opt.param_groups[0]["alpha"]
    for i in oa:
        assert float(oa[i]["step"]) == float(ob[i]["step"]) == steps
        np.testing.assert_allclose(
            oa[i]["square_avg"].numpy(),
            current_square_avg(ob[i], alpha).numpy(),
            rtol=1e-3,
            atol=1e-12,
        )


def test_only_the_flat_true_reward_single_pass_agent_is_fused():
    assert flat(True).agent.fused is not None
    assert flat(False).agent.fused is None
    assert flat(True, base_epochs=2).agent.fused is None
    assert flat(True, base_reward="shaping").agent.fused is None
    assert flat(True, options=["get_wood"]).agent.fused is None


@pytest.mark.parametrize("noop", [False, True])
def test_one_update_equals_autograd(noop):
    """Same rollout (with episode ends, so truncation bootstraps run) -> same new weights, losses
    and optimizer state."""
    a, b = flat(False, mask_repeated_noop=noop), flat(True, mask_repeated_noop=noop)
    ends = 0
    for _ in range(25):  # the autograd agent collects; both learn from its rollouts
        a.collect()
        ends += int(a.buf.episode_ends.sum())
        b.buf = a.buf
        sa = a.agent.update(a.buf)
        sb = b.agent.update(a.buf)
        b.agent.load_state_dict(b.agent.state_dict())  # and a flush + reload changes nothing
        for x, y in zip(params(a), params(b), strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-6)
        for k in ("base_pg_loss", "base_v_loss", "base_entropy"):
            assert sa[k] == pytest.approx(sb[k], rel=1e-4, abs=1e-6), k
    assert ends >= 10  # every env's first episode was truncated at 100 steps
    assert_same_optimizer_state(a, b, steps=25)


def test_training_runs_match():
    """Whole runs: the same episodes (the same actions) and nearly the same weights."""
    a, b = flat(False), flat(True)
    a.run()
    b.run()
    assert [e[1:] for e in a.episodes] == [e[1:] for e in b.episodes]
    for x, y in zip(params(a), params(b), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-3, atol=1e-5)


def test_untouched_columns_decay_when_next_touched():
    """A first-layer column that no rollout touched for k updates keeps its weights, and its
    average owes alpha^k (recorded, applied on its next touch) - what the eager update computes."""
    t = flat(True)
    t.collect()
    t.agent.update(t.buf)
    w1 = t.agent.base_actor.net[0].weight
    state = t.agent.base_opt.state[w1]
    col = int(np.flatnonzero(state["square_avg"].numpy().any(axis=0))[0])
    v0, w0 = state["square_avg"][:, col].clone(), w1[:, col].detach().clone()
    t.buf.obs[..., col] = 0.0  # the next rollouts never see this input column
    for _ in range(3):
        t.agent.update(t.buf)
    assert int(state["row_step"][col]) == 1 and float(state["step"]) == 4
    alpha = t.agent.base_opt.param_groups[0]["alpha"]
    current = current_square_avg(state, alpha)
    np.testing.assert_allclose(current[:, col].numpy(), v0.numpy() * alpha**3, rtol=1e-6)
    assert torch.equal(w1[:, col].detach(), w0)
    # an eager (autograd) step of the same optimizer first applies the owed decay
    eager_zero_step(t)
    state = t.agent.base_opt.state[w1]
    assert "row_step" not in state
    np.testing.assert_allclose(
        state["square_avg"].numpy(), current.numpy() * alpha, rtol=1e-6, atol=1e-30
    )


def test_acting_matches_the_torch_actor():
    t = flat(True)
    t.collect()
    t.agent.update(t.buf)
    obs = t.buf.obs[0]
    with torch.no_grad():
        ref = torch.softmax(t.agent.base_actor(torch.from_numpy(obs)), -1).numpy()
    np.testing.assert_allclose(t.agent.fused.probs(obs), ref, rtol=1e-5, atol=1e-7)


def test_an_eager_step_between_fused_updates_is_taken_into_account():
    """The fused update keeps the optimizer's state as views of its own memory; an eager step
    of the optimizer in between (which replaces some of that state) and a flat parameter
    buffer must not make it drift from the autograd agent doing the same."""
    a, b = flat(False), flat(True)
    for i in range(6):
        a.collect()
        a.agent.update(a.buf)
        b.agent.update(a.buf)
        if i % 2 == 0:
            eager_zero_step(a)
            eager_zero_step(b)
    for x, y in zip(params(a), params(b), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-6)
    assert_same_optimizer_state(a, b, steps=9)
