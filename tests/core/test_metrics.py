"""core.metrics: the one definition of success and of steps to a level."""

from optlib.core.metrics import (
    MIN_EPISODES,
    first_step_at,
    first_step_staying_at,
    is_success,
    mean_or_none,
    steps_to_fraction,
)


def rows(values, episodes=MIN_EPISODES):
    return [
        {"step": 1000 * (i + 1), "success_rate": v, "mean_reward": v, "episodes": episodes}
        for i, v in enumerate(values)
    ]


def test_success_prefers_the_envs_word():
    assert is_success(False, 0.0, {"success": True})
    assert not is_success(True, 1.0, {"goal_reached": False})
    assert is_success(True, 0.5, {}) and not is_success(True, 0.0, {})
    assert not is_success(False, 1.0, {})  # truncated episodes never succeed by reward


def test_first_step_at_and_staying_at():
    curve = rows([0.2, 0.95, 0.5, 0.91, 0.93])
    assert first_step_at(curve, "success_rate", 0.9) == 2000
    assert first_step_staying_at(curve, "success_rate", 0.9) == 4000
    assert first_step_at(curve, "success_rate", 0.99) is None
    assert first_step_staying_at(rows([0.95, 0.2]), "success_rate", 0.9) is None


def test_windows_with_too_few_episodes_do_not_count():
    few = rows([1.0, 1.0], episodes=MIN_EPISODES - 1) + rows([0.0, 0.95])[1:]
    assert first_step_at(few, "success_rate", 0.9) == 2000  # the third row, step 2000 of its own
    assert first_step_at(rows([1.0], episodes=5), "success_rate", 0.9) is None
    # NaN windows (no episode ended) never count
    assert first_step_at(rows([float("nan"), 0.9]), "success_rate", 0.9) == 2000


def test_steps_to_fraction_and_censored_means():
    curve = rows([0.1, 0.45, 0.5])
    assert steps_to_fraction(curve, 0.5, 0.9) == 2000
    assert steps_to_fraction(curve, 0.0, 0.9) is None
    assert mean_or_none([None, 2.0, 4.0]) == 3.0
    assert mean_or_none([None, None]) is None


def test_successes_is_is_success_over_a_batch_and_reads_the_ended_episodes_info():
    import numpy as np

    from optlib.core.metrics import is_success, successes

    ended = np.array([True, True, True, False])
    te = np.array([True, True, False, False])
    r = np.array([1.0, -0.3, 0.0, 1.0])
    assert successes(ended, te, r, {}).tolist() == [True, False, False, False]
    assert [is_success(t, x, {}) for t, x in zip(te, r, strict=True)][:3] == [True, False, False]
    # the env's own word wins; after a same-step reset it is the ended episode's final_info
    info = {"goal_reached": np.zeros(4, bool), "final_info": {"goal_reached": ended & te}}
    assert successes(ended, te, r, info).tolist() == [True, True, False, False]
    assert successes(ended, te, r, {"success": np.ones(4, bool)}).tolist() == [1, 1, 1, 0]
