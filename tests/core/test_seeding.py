"""The env seeds of a run's worlds (core/seeding.py): the recorded layout where it fits, and no
world shared between a run's training, evaluation and recorded experience beyond it."""

from __future__ import annotations

import numpy as np

from optlib.core.limits import MAX_ENVS, MAX_SEED, MAX_WORLDS
from optlib.core.seeding import (
    WORLD_BLOCKS,
    annex_world_seed,
    seed_everything,
    world_seed,
    world_seeds,
)


def test_the_first_worlds_keep_the_layout_every_recorded_figure_used():
    assert world_seeds(3, "train", 3) == [3000, 3001, 3002]
    assert world_seeds(3, "eval", 2) == [3500, 3501]
    assert world_seeds(3, "experience", 2) == [3700, 3701]


def test_no_two_streams_or_run_seeds_share_a_world_past_their_blocks():
    # before: training's world 500 was evaluation's world 0 with 1,024 envs, and experience
    # episode 300 was the next seed's first training world
    seen: dict[int, tuple[int, str]] = {}
    for run in (0, 1, 2, MAX_SEED):
        for stream in WORLD_BLOCKS:
            for s in world_seeds(run, stream, MAX_ENVS):
                assert s not in seen, (s, (run, stream), seen[s])
                seen[s] = (run, stream)
    assert world_seed(1, "train", 500) > (MAX_SEED + 1) * 1000


def test_annexation_walks_on_worlds_no_run_trains_or_is_evaluated_on():
    # before: 900_000 + seed * 1000 + w, run seed 900's training worlds
    runs = (0, 1, 900, 1400, MAX_SEED)
    taken = {s for r in runs for stream in WORLD_BLOCKS for s in world_seeds(r, stream, MAX_ENVS)}
    top = world_seed(MAX_SEED, "experience", 2**17 - 1 + 300)  # the last overflow world
    annex = set()
    for r in runs:
        for purpose in ("eval", "calib"):
            got = {annex_world_seed(r, purpose, i) for i in (0, 1, MAX_WORLDS - 1)}
            assert not got & taken and not got & annex and min(got) > top
            annex |= got


def test_a_world_seed_beyond_the_blocks_resets_an_env_the_same_way_twice():
    from optlib.envs.catalog import family

    big = world_seed(MAX_SEED, "experience", 100_000)
    assert np.random.default_rng(big).integers(10) == np.random.default_rng(big).integers(10)
    env = family("craftworld").make_env("plank")
    a, _ = env.reset(seed=big)
    b, _ = env.reset(seed=big)
    c, _ = env.reset(seed=big + 1)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_seed_everything_gives_the_same_draws_for_the_same_seed():
    a = seed_everything(7).integers(1 << 30, size=4)
    b = seed_everything(7).integers(1 << 30, size=4)
    assert (a == b).all()
