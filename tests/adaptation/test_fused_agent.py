"""The hierarchical agent's fused updates (numpy, no autograd) are the autograd updates, to float
rounding: the high level (plain and symmetric, option masks, an entropy bonus) and the base
network (symmetric and plain first layers, A2C's and PPO's passes, masks, self-imitation)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from optlib.adaptation.config import for_env, preset
from optlib.adaptation.optim import current_square_avg
from optlib.adaptation.trainer import Trainer

SETTINGS = {
    # the default agent: symmetric base network, two passes, self-imitation, masks
    "default": dict(preset("default")),
    # a plain base network, the env's reward, one pass; a symmetric high level with entropy
    "plain": dict(base_reward="true", mask_unavailable=True, base_gamma=0.95, high_symmetric=True),
    # options only, masked where they cannot start, an entropy bonus
    "options": dict(
        base=False, options=["get_wood", "use_workshop0"], mask_unavailable=True, ent_coef=0.05
    ),
}


def kitchen_setting() -> dict:
    """The Kitchen's default agent on put_egg_on_countertop with one recipe option removed (a
    plain base network, two passes, self-imitation, the thesis's entropy on the high level)."""
    from optlib.adaptation.kitchen_experiment import recipe_options

    task = "put_egg_on_countertop-v000"
    return dict(task=task, options=recipe_options("kitchen", task)[:-1])


MINIGRID = dict(
    task="UnlockLocal",
    options=["pick_up_red_key", "pick_up_green_key", "pick_up_blue_key", "drop"],
    mask_repeated_noop=True,
    mask_backtrack=True,
    base_sil=True,
)
"""The MiniGrid stream's agent (``tuned`` with the move masks and self-imitation)."""


def hierarchical(fused: bool, setting: str, **kw) -> Trainer:
    if setting == "minigrid":
        pytest.importorskip("minigrid")
        cfg = dict(preset("tuned", "minigrid"), **MINIGRID)
        cfg.update(total_steps=3000, log_every=3000, checkpoint_every=0, eval_episodes=0, seed=3)
        return Trainer(for_env("minigrid", **{**cfg, **kw}), fused=fused)
    if setting == "kitchen":
        cfg = dict(preset("default", "kitchen"), **kitchen_setting())
        cfg.update(total_steps=3000, log_every=3000, checkpoint_every=0, eval_episodes=0, seed=3)
        return Trainer(for_env("kitchen", **{**cfg, **kw}), fused=fused)
    base = dict(
        task="plank",
        options=["get_wood"],
        base=True,
        total_steps=3000,
        log_every=3000,
        checkpoint_every=0,
        eval_episodes=0,
        seed=3,
    )
    base.update(SETTINGS[setting])
    base.update(kw)
    return Trainer(for_env("craftworld", **base), fused=fused)


def params(t: Trainer) -> list[np.ndarray]:
    nets = (t.agent.high_actor, t.agent.high_critic, t.agent.base_actor, t.agent.base_critic)
    return [p.detach().numpy().copy() for net in nets if net is not None for p in net.parameters()]


def test_each_network_is_fused_where_the_numpy_path_covers_it():
    """The high level always (unless fused=False); the base network with its own critic and a
    plain or symmetric first layer, no off-policy term; the flat agent through adaptation.fused."""
    assert hierarchical(True, "default").agent.fused_high is not None
    assert hierarchical(True, "options").agent.fused_high is not None
    assert hierarchical(False, "options").agent.fused_high is None
    assert hierarchical(True, "default").agent.fused_base is not None
    assert hierarchical(True, "plain").agent.fused_base is not None
    assert hierarchical(False, "default").agent.fused_base is None
    for kw in (
        {"base_shared_critic": True},
        {"base_factored": True},
        {"offpolicy": True, "mode": "primitive"},
        {"base": False},
    ):
        assert hierarchical(True, "plain", **kw).agent.fused_base is None, kw
    flat = hierarchical(True, "plain", options=[], base_gamma=None, mask_unavailable=False)
    assert flat.agent.fused is not None  # adaptation.fused's
    assert flat.agent.fused_base is None and flat.agent.fused_high is None


@pytest.mark.parametrize("setting", [*sorted(SETTINGS), "kitchen", "minigrid"])
def test_updates_equal_autograd(setting):
    """The autograd agent collects; both learn from its rollouts and, with self-imitation, from
    the same replay samples: the same weights, losses and optimizer state after 20 updates. On
    MiniGrid, whose base network learns faster, a rounding difference grows from update to
    update (past 1e-5 within twenty): 6 updates there, weights to 1e-5."""
    a, b = hierarchical(False, setting), hierarchical(True, setting)
    b.agent.load_state_dict(a.agent.state_dict())  # the same start (their inits are equal too)
    if a.sil is not None:  # a replay to imitate from the start: a rollout's episodes, as ended
        a.collect()
        buf, base = a.buf, a.agent.base_index
        for i in range(buf.N):
            for t in range(buf.T):
                act = buf.base_actions[t, i] if buf.choices[t, i] == base else -1
                a.sil.record(i, buf.obs[t, i], act, buf.base_masks[t, i], 1.0, 0.99)
            a.sil.end_episode(i, True)
    sil_steps = 0
    for _ in range(6 if setting == "minigrid" else 20):
        a.collect()
        sa, sb = a.agent.update(a.buf), b.agent.update(a.buf)
        if a.sil is not None:
            replay = copy.deepcopy(a.sil)  # the same batches for both
            sa.update(a.agent.sil_update(a.sil))
            sb.update(b.agent.sil_update(replay))
            sil_steps += "sil_pg_loss" in sa
        assert sa.keys() == sb.keys()
        for k in sa:
            assert sa[k] == pytest.approx(sb[k], rel=1e-4, abs=1e-6), k
        # (default: with the masked bootstrap's larger base targets, one weight in 133,824
        # rounds 1.2e-6 apart after 20 updates)
        tol = dict(rtol=1e-3, atol=1e-5) if setting == "minigrid" else dict(rtol=1e-4, atol=2e-6)
        for x, y in zip(params(a), params(b), strict=True):
            np.testing.assert_allclose(x, y, **tol)
    assert sa.get("base_frac", 1.0) > 0
    assert sil_steps > 0 or a.sil is None
    for opt in ("high_opt", "base_opt"):
        if getattr(a.agent, opt) is None:
            continue
        oa, ob = (getattr(t.agent, opt).state_dict()["state"] for t in (a, b))
        alpha = getattr(a.agent, opt).param_groups[0]["alpha"]
        for i in oa:  # b's untouched rows owe their decay (optim.current_square_avg applies it)
            assert float(oa[i]["step"]) == float(ob[i]["step"])
            np.testing.assert_allclose(
                oa[i]["square_avg"].numpy(),
                current_square_avg(ob[i], alpha).numpy(),
                rtol=1e-3,
                atol=1e-12,
            )


def test_symmetric_forward_and_backward_match_autograd():
    """The symmetric actor's outputs and its weight gradients on a batch of real observations."""
    t = hierarchical(True, "default")
    t.collect()
    x = t.buf.obs.reshape(-1, t.buf.obs_dim)
    net, fused = t.agent.base_actor, t.agent.fused_base.actor
    out, cache = fused.forward(x)
    dout = np.random.default_rng(0).standard_normal(out.shape).astype(np.float32)
    ref = net(torch.from_numpy(x))
    (ref * torch.from_numpy(dout)).sum().backward()
    np.testing.assert_allclose(out, ref.detach().numpy(), rtol=1e-5, atol=1e-6)
    rows, first, small = fused.backward(cache, dout)
    grads = [p.grad.numpy() for p in net.parameters()]
    dense = grads[0].T  # input-major, as the fused rows
    np.testing.assert_allclose(first, dense[rows], rtol=1e-4, atol=1e-6)
    untouched = np.setdiff1d(np.arange(dense.shape[0]), rows)
    assert not dense[untouched].any()  # rows no view read have no gradient
    for g, ref_g in zip(small, grads[1:], strict=True):
        np.testing.assert_allclose(g, ref_g, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("level", ["high", "base"])
def test_acting_matches_the_torch_actor(level):
    t = hierarchical(True, "default")
    t.collect()
    obs = t.buf.obs[0]
    net, fused = getattr(t.agent, f"{level}_actor"), getattr(t.agent, f"fused_{level}")
    with torch.no_grad():
        ref = torch.softmax(net(torch.from_numpy(obs)), -1).numpy()
    np.testing.assert_allclose(fused.actor.probs(obs), ref, rtol=1e-5, atol=1e-7)


def test_a_batch_changed_in_place_is_read_again():
    """The touched columns are remembered for a read-only batch only: the same writeable array
    changed between two calls gives the second call's outputs."""
    t = hierarchical(True, "default")
    t.collect()
    net, fused = t.agent.base_actor, t.agent.fused_base.actor
    x = t.buf.obs[0].copy()
    fused.probs(x)
    x[:] = t.buf.obs[1]
    with torch.no_grad():
        ref = torch.softmax(net(torch.from_numpy(x)), -1).numpy()
    np.testing.assert_allclose(fused.probs(x), ref, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("setting", ["default", "options"])
def test_whole_runs_match(setting):
    """Whole runs: the same episodes and nearly the same weights."""
    a, b = hierarchical(False, setting), hierarchical(True, setting)
    a.run()
    b.run()
    assert [e[1:] for e in a.episodes] == [e[1:] for e in b.episodes]
    for x, y in zip(params(a), params(b), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-3, atol=1e-5)


def test_columns_are_found_once_for_the_last_two_read_only_batches():
    """An update's batch, then its next observations, then the batch again: the columns, weight
    rows and first-layer products of the batch are the ones found first (no search again); a
    third batch pushes the oldest out, and a writeable batch is never remembered."""
    from optlib.adaptation.fused_agent import _Columns

    rng = np.random.default_rng(0)
    inv = np.stack([rng.permutation(40) for _ in range(8)])
    columns = _Columns(inv)

    def batch(rows: int) -> np.ndarray:
        x = (rng.random((rows, 40)) < 0.1).astype(np.float32)
        x.flags.writeable = False
        return x

    x, nxt, third = batch(50), batch(10), batch(32)
    first = columns.of(x)
    assert np.array_equal(first[0], np.flatnonzero(x.any(axis=0)))
    columns.of(nxt)
    assert all(a is b for a, b in zip(columns.of(x), first, strict=True))
    columns.of(third)  # x was used last: still remembered, nxt pushed out
    assert columns.of(x)[2] is first[2]
    assert columns.of(nxt)[2] is not columns.of(third)[2]
    live = np.array(x)  # writeable: found again on every call
    assert columns.of(live)[2] is not columns.of(live)[2]
