"""Top-p / top-k / threshold selection over affinities."""

import numpy as np
import pytest

from optlib.core.errors import InvalidInputError, OptlibError
from optlib.retrieval.topp import Selection, select, selection, sigmoid


def brute_top_p(logits, p):
    a = sigmoid(logits).astype(np.float64)
    order = np.lexsort((np.arange(len(a)), -logits))
    mass = np.cumsum(a[order]) / a.sum()
    m = int(np.searchsorted(mass, p, side="left")) + 1
    return order[: min(m, len(a))]


@pytest.mark.parametrize("n", [1, 5, 15, 1000, 20000])
@pytest.mark.parametrize("p", [0.1, 0.5, 0.9, 0.99])
def test_top_p_matches_a_full_sort(n, p):
    rng = np.random.default_rng(n)
    logits = (rng.standard_normal(n) * 4).astype(np.float32)
    idx, aff = select(logits, Selection("top_p", p))
    expect = brute_top_p(logits, p)
    assert idx.tolist() == expect.tolist()
    assert np.allclose(aff, sigmoid(logits[idx]))
    assert np.all(np.diff(aff) <= 0)  # best first


def test_top_p_is_the_smallest_prefix_reaching_p():
    logits = np.array([5.0, 5.0, -6.0, -6.0, -6.0], np.float32)  # two needed, three clearly not
    idx, _ = select(logits, Selection("top_p", 0.99))
    assert sorted(idx.tolist()) == [0, 1]
    idx, _ = select(logits, Selection("top_p", 0.3))
    assert idx.tolist() == [0]  # a tie is broken by index
    idx, _ = select(logits, Selection("top_p", 1.0))
    assert idx.tolist()[:2] == [0, 1] and len(idx) == 5


def test_top_k_and_threshold():
    logits = np.array([0.0, 3.0, -2.0, 1.0], np.float32)
    idx, aff = select(logits, Selection("top_k", 2))
    assert idx.tolist() == [1, 3]
    idx, aff = select(logits, Selection("threshold", 0.5))
    assert idx.tolist() == [1, 3, 0]
    assert np.all(aff >= 0.5)
    idx, _ = select(logits, Selection("top_k", 10))
    assert idx.tolist() == [1, 3, 0, 2]


@pytest.mark.parametrize(
    "kw",
    [
        {"top_p": 0.0},
        {"top_p": 1.5},
        {"top_p": -0.1},
        {"top_p": float("nan")},
        {"top_k": 0},
        {"threshold": 1.2},
        {"top_p": 0.9, "top_k": 3},
    ],
)
def test_bad_selection_is_a_clear_error(kw):
    with pytest.raises(InvalidInputError) as exc:
        selection(**kw)
    assert isinstance(exc.value, OptlibError)
    assert "\n" not in str(exc.value)


def test_selection_none_and_values():
    assert selection() is None
    assert selection(top_p=1.0) == Selection("top_p", 1.0)
    assert selection(top_k=3).value == 3


def test_sigmoid_is_safe_for_extreme_logits():
    with np.errstate(all="raise"):
        a = sigmoid(np.array([-1e4, 0.0, 1e4], np.float32))
    assert a[0] >= 0 and a[1] == pytest.approx(0.5) and a[2] == pytest.approx(1.0)
