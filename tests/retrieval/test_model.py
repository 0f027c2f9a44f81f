"""The key + query-network model learns which options a task needs (synthetic tasks)."""

import numpy as np
import pytest

from optlib.core.errors import IntegrityError, InvalidInputError
from optlib.retrieval.metrics import calibrate_top_p, evaluate, set_metrics
from optlib.retrieval.model import IndexModel, ModelConfig, features, predict_logits, train_bce
from optlib.retrieval.topp import Selection

N_GOALS, N_ITEMS, N_OPT = 6, 12, 15


def synthetic(n, seed):
    """Goal g needs options {g, g+6}; items 0/1 in the world decide an alternative (12 or 13)."""
    rng = np.random.default_rng(seed)
    goals = rng.integers(0, N_GOALS, n)
    obs = (rng.random((n, N_ITEMS)) < 0.5).astype(np.float32)
    y = np.zeros((n, N_OPT), np.float32)
    y[np.arange(n), goals] = 1
    y[np.arange(n), goals + N_GOALS] = 1
    alt = np.where(obs[:, 0] > 0.5, 12, 13)
    y[np.arange(n), alt] = 1
    return features(obs, np.eye(N_GOALS, dtype=np.float32)[goals]), y


def fit(seed=0, epochs=30):
    x, y = synthetic(1500, seed=1)
    cfg = ModelConfig(obs_dim=N_ITEMS, goal_dim=N_GOALS, dim=16, hidden=[64])
    import torch

    torch.manual_seed(seed)
    model = IndexModel(cfg, N_OPT)
    hist = train_bce(model, x, y, epochs=epochs, seed=seed, lr=3e-3)
    return model, hist


def test_learns_needed_options_and_generalises():
    model, hist = fit()
    assert hist[-1] < hist[0] * 0.2
    xv, yv = synthetic(300, seed=2)
    p, _ = calibrate_top_p(predict_logits(model, xv), yv)
    xt, yt = synthetic(300, seed=3)
    m = evaluate(predict_logits(model, xt), yt, Selection("top_p", p))
    assert m["recall"] >= 0.97
    assert m["set_ratio"] <= 1.3
    assert m["mean_needed"] == pytest.approx(3.0)


def test_same_seed_same_model():
    a, ha = fit(seed=4, epochs=3)
    b, hb = fit(seed=4, epochs=3)
    assert ha == hb
    assert np.array_equal(a.keys.detach().numpy(), b.keys.detach().numpy())


def test_query_state_round_trip_and_shape_checks():
    model, _ = fit(epochs=1)
    other = IndexModel(model.cfg, 0)
    other.load_query_state(model.query_state())
    x, _ = synthetic(4, seed=5)
    import torch

    with torch.no_grad():
        assert torch.equal(
            model.query_net(torch.from_numpy(x)), other.query_net(torch.from_numpy(x))
        )
    bad = dict(model.query_state())
    k = next(iter(bad))
    bad[k] = bad[k][:1]
    with pytest.raises(IntegrityError, match=k):
        other.load_query_state(bad)
    with pytest.raises(IntegrityError, match="lack"):
        other.load_query_state({})
    assert ModelConfig.from_dict(model.cfg.to_dict()) == model.cfg


def test_training_input_errors():
    model, _ = fit(epochs=1)
    with pytest.raises(InvalidInputError):
        train_bce(model, np.zeros((0, 18), np.float32), np.zeros((0, N_OPT)), epochs=1, seed=0)
    x, y = synthetic(8, seed=0)
    with pytest.raises(InvalidInputError):
        train_bce(model, x, y, epochs=0, seed=0)
    with pytest.raises(InvalidInputError):
        features(np.zeros((2, 3)), np.zeros((3, 2)))


def test_set_metrics_by_hand():
    m = set_metrics([{0, 1, 2}, {0}], [{0, 1}, {0, 3}], plans=[[{0, 1}], [{0, 3}, {0}]])
    assert m["recall"] == pytest.approx((1.0 + 0.5) / 2)
    assert m["precision"] == pytest.approx((2 / 3 + 1.0) / 2)
    assert m["full_recall"] == pytest.approx(0.5)
    assert m["solvable"] == pytest.approx(1.0)
    assert m["set_ratio"] == pytest.approx(2.0 / 2.0)


def test_fit_is_single_threaded_whatever_the_callers_threads():
    """A fixed thread count keeps the rounding, so a seed's index is the same on any machine
    and load; the caller's own count is restored."""
    import torch

    class Recording(IndexModel):
        threads: set[int] = set()

        def forward(self, x):
            self.threads.add(torch.get_num_threads())
            return super().forward(x)

    x, y = synthetic(300, seed=1)
    cfg = ModelConfig(obs_dim=N_ITEMS, goal_dim=N_GOALS, dim=16, hidden=[64])
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        model = Recording(cfg, N_OPT)
        train_bce(model, x, y, epochs=2, seed=0)
        predict_logits(model, x)
        assert Recording.threads == {1}
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_set_ratio_is_null_where_no_task_needs_an_option():
    # before: NaN, which the library refuses to store: `index fit` on a library whose options
    # no task needs trained to the end and then failed on "not valid JSON data"
    m = set_metrics([{0}, set()], [set(), set()])
    assert m["set_ratio"] is None and m["mean_set"] == 0.5 and m["recall"] == 1.0
