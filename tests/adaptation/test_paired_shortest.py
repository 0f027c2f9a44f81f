"""Table 2's steps column pairs each solved episode with the shortest path of its own world."""

from __future__ import annotations

import json

import numpy as np
import pytest

from optlib.adaptation.collector import SingleEnvs
from optlib.adaptation.config import for_env
from optlib.adaptation.experiments import TABLE2, longest_first, run_rows
from optlib.adaptation.paired_shortest import CACHE, paired_steps, search_window, shortest_of_starts
from optlib.adaptation.trainer import Trainer
from optlib.envs.catalog import family
from optlib.envs.craftworld.shortest import shortest_steps
from optlib.envs.smdp import SMDPEnv
from optlib.envs.starts import reset_to_start


def test_single_envs_hand_back_where_each_ended_episode_began():
    api = family("craftworld")
    envs = [SMDPEnv(api.make_env("plank"), [], mode="teleport", base=True) for _ in range(3)]
    first = [envs[i].reset(seed=40 + i)[0] for i in range(3)]
    single = SingleEnvs(envs, np.random.default_rng(0), starts=[{"seed": 40 + i} for i in range(3)])
    began = {i: first[i] for i in range(3)}  # the observation each running episode began on
    rng, checked = np.random.default_rng(1), 0
    obs = np.stack(first).astype(np.float32)
    for _ in range(400):
        actions = rng.integers(0, 5, 3)
        out = single.step(obs, actions, np.ones(3, bool), np.ones(3, bool))
        for i in np.flatnonzero(out["ended"]):
            replay = api.make_env("plank")
            np.testing.assert_array_equal(reset_to_start(replay, out["starts"][i])[0], began[i])
            began[i] = out["new_obs"][i]
            checked += 1
        obs = out["new_obs"]
    assert checked >= 3  # a random walk ends a few episodes at the time limit


def test_the_ratio_is_over_the_same_worlds_and_the_searches_are_kept(tmp_path):
    worlds = [{"seed": 123_456}, {"seed": 123_457}]
    best = shortest_of_starts("craftworld", "plank", worlds)
    env = family("craftworld").make_env("plank")
    env.reset(seed=123_456)
    assert best[0] == shortest_steps(env.unwrapped.state, env.max_steps) == 8
    window = [
        {"steps": best[0] + 2, "success": True, "start": worlds[0]},
        {"steps": best[1] + 4, "success": True, "start": worlds[1]},
        {"steps": 300, "success": False, "start": {"seed": 1}},  # unsolved: not counted
    ]
    got = paired_steps("craftworld", "plank", window, tmp_path)
    assert got["episodes"] == 2
    assert got["steps"] == pytest.approx((best[0] + best[1] + 6) / 2)
    assert got["shortest"] == pytest.approx((best[0] + best[1]) / 2)
    assert got["ratio"] == pytest.approx(got["steps"] / got["shortest"])

    kept = json.loads((tmp_path / CACHE).read_text())
    assert kept["shortest"] == best
    kept["shortest"] = [s + 1 for s in best]  # read back, not searched again
    (tmp_path / CACHE).write_text(json.dumps(kept))
    again = paired_steps("craftworld", "plank", window, tmp_path)
    assert again["shortest"] == pytest.approx(got["shortest"] + 1)
    window[0]["steps"] += 1  # other episodes: searched afresh
    assert paired_steps("craftworld", "plank", window, tmp_path)["shortest"] == got["shortest"]
    assert paired_steps("craftworld", "plank", window[2:]) is None


def test_a_run_records_the_starts_of_its_last_window():
    cfg = for_env(
        "craftworld", task="plank", options=["get_wood"], base=True, total_steps=1200, window=600
    )
    t = Trainer(cfg, None)
    t.run()
    window = t.window_episodes()
    ended = [e for e in t.episodes if e[0] > t.step - 600]
    assert [w["steps"] for w in window] == [e[3] for e in ended]
    assert [w["success"] for w in window] == [e[2] for e in ended]
    assert len(t.window_starts) == len(window)  # the older ones are let go as the run goes
    assert t.result(evaluate=False).window == window


def test_a_checkpoint_from_before_the_starts_resumes_and_records_the_next_episodes():
    cfg = for_env(
        "craftworld", task="plank", options=["get_wood"], base=True, total_steps=4000, window=2000
    )
    t = Trainer(cfg, None)
    t.run(until=1000)
    state = t.state_dict()
    del state["env_starts"], state["window_starts"]  # as an older optlib wrote it
    resumed = Trainer(cfg, None)
    resumed.load_state_dict(state)
    resumed.run()
    window = resumed.window_episodes()
    unbroken = Trainer(cfg, None)
    unbroken.run()
    # the episodes running at step 1000 lost their starts, but all ended before the window
    assert window and window == unbroken.window_episodes()
    assert resumed.collector.envs.starts.count(None) == 0  # each env has begun a named one


def test_the_pool_gets_the_base_rows_first_then_the_rows_that_can_solve():
    # Table 2's rows: 0 options, 1-2 base, 3-4 never solved, 5 options, 6 base, 7 never solved
    order = longest_first(TABLE2, seeds=2)
    assert [j // 2 for j in order] == [1, 1, 2, 2, 6, 6, 0, 0, 5, 5, 3, 3, 4, 4, 7, 7]
    assert order[:2] == [2, 3]  # seeds in order within a row


def test_the_workers_search_each_window_as_their_run_ends(tmp_path):
    """Table 2's runs come back in the rows' order, whatever order the pool ran them in, and
    each worker leaves its run's searches in the run folder (``then``)."""
    rows = [TABLE2[0], TABLE2[1]]  # options only (learns in 300 steps), then a base row
    done = run_rows(
        "craftworld", rows, seeds=1, steps=300, workers=2, out_dir=tmp_path, then=search_window
    )
    assert [(row.label, r.agent_config().base) for row, (r,) in done] == [
        (rows[0].label, False),
        (rows[1].label, True),
    ]
    (row0,) = done[0][1]
    assert any(w["success"] for w in row0.window)
    cache = tmp_path / "row0" / "seed0" / CACHE
    kept = json.loads(cache.read_text())
    solved = [w for w in row0.window if w["success"]]
    assert kept["shortest"] == shortest_of_starts(
        "craftworld", "plank", [w["start"] for w in solved]
    )
