"""The evaluation pass: base-network segments and the stored artifacts' shapes."""

from __future__ import annotations

import numpy as np

from optlib.adaptation.agent import pick
from optlib.adaptation.config import for_env
from optlib.adaptation.evaluation import play
from optlib.adaptation.networks import mlp_from_numpy
from optlib.adaptation.trainer import Trainer


def test_segments_and_weights():
    cfg = for_env(
        "craftworld",
        task="plank",
        options=["get_wood"],
        base=True,
        total_steps=500,
        eval_episodes=6,
        seed=4,
    )
    t = Trainer(cfg)
    t.run()
    res = t.result()
    seg = res.artifacts["base_segments"]
    n = len(seg["lengths"])
    assert n > 0 and res.metrics["eval_segments"] == n
    assert seg["start_obs"].shape == seg["end_obs"].shape == (n, t.obs_dim)
    assert (seg["lengths"] >= 1).all()
    assert set(np.unique(seg["next_option"])) <= {-2, -1, 0}
    assert set(np.unique(seg["episode"])) <= set(range(6))
    # a segment's next option is never the base itself, and segments of one episode share success
    for e in np.unique(seg["episode"]):
        assert len(set(seg["success"][seg["episode"] == e])) == 1
    arch = res.config["architecture"]
    actor = mlp_from_numpy(res.artifacts["base_actor"], arch["base_actor"])
    assert actor.n_out == 5 and arch["obs_dim"] == 2091
    assert res.metrics["eval_episodes"] == 6


def test_same_seed_same_result():
    cfg = for_env(
        "craftworld",
        task="plank",
        options=["get_wood", "use_workshop0"],
        base=True,
        total_steps=400,
        eval_episodes=2,
        seed=9,
    )
    a, b = Trainer(cfg), Trainer(cfg)
    a.run()
    b.run()
    assert a.episodes == b.episodes
    ra, rb = a.result(), b.result()
    for k, v in ra.artifacts["base_actor"].items():
        np.testing.assert_array_equal(v, rb.artifacts["base_actor"][k])


def test_batched_flat_agent_matches_single_envs():
    # The flat agent (no options) on the batched numpy env: the same worlds, actions and updates
    # as on num_envs single envs, just faster.
    kw = dict(
        task="plank",
        options=[],
        base=True,
        base_reward="true",
        total_steps=1000,
        seed=5,
        eval_episodes=0,
        checkpoint_every=0,
    )
    a = Trainer(for_env("craftworld", **kw))
    b = Trainer(for_env("craftworld", **kw), batched=True)
    a.run()
    b.run()
    assert a.episodes == b.episodes and len(a.episodes) > 0
    for k, v in a.agent.base_actor.state_dict().items():
        assert np.array_equal(v.numpy(), b.agent.base_actor.state_dict()[k].numpy()), k


def test_relocate_after_option_moves_the_agent_and_keeps_next_obs_consistent():
    kw = dict(task="plank", options=["get_wood"], base=True, seed=6, eval_episodes=0)
    moved = Trainer(for_env("craftworld", relocate_after_option=True, **kw))
    stay = Trainer(for_env("craftworld", **kw))
    moved.collect()
    stay.collect()
    buf = moved.buf
    ends = buf.episode_ends.astype(bool)
    # the next decision is made from where the agent was moved to
    for t in range(buf.T - 1):
        for i in range(buf.N):
            if not ends[t, i]:
                np.testing.assert_array_equal(buf.next_obs[t, i], buf.obs[t + 1, i])
    option_steps = buf.choices == 0
    assert option_steps.any()
    assert not np.array_equal(moved.buf.next_obs, stay.buf.next_obs)


def test_play_runs_one_episode_per_world_in_order_and_greedy_draws_nothing():
    cfg = for_env(
        "craftworld", task="plank", options=["get_wood"], base=True, total_steps=800, seed=2
    )
    t = Trainer(cfg)
    t.run()
    seeds = [50, 51, 52, 53, 54, 55, 56, 57, 58, 59, 60, 61]  # more worlds than envs
    sampled = play(t, seeds)
    assert [e["seed"] for e in sampled] == seeds
    assert all(1 <= e["steps"] <= t.envs[0].env.unwrapped.max_steps for e in sampled)
    assert play(t, seeds) == sampled  # its own generator: the same again
    greedy = play(t, seeds, greedy=True)
    assert [e["seed"] for e in greedy] == seeds
    assert play(t, seeds[::-1], greedy=True) == greedy[::-1]  # a world's episode is its own
    assert play(t, []) == []


def test_greedy_pick_is_the_most_probable_entry():
    probs = np.array([[0.1, 0.6, 0.3], [0.5, 0.2, 0.3]])
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    np.testing.assert_array_equal(pick(probs, rng, greedy=True), [1, 0])
    assert rng.bit_generator.state == state
    assert pick(probs, rng).shape == (2,)
