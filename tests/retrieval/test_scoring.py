"""Scoring one query against many keys: the int8 backend returns the float32 backend's sets."""

import numpy as np
import pytest

from optlib.core.errors import InvalidInputError
from optlib.retrieval.bench import synthetic_index
from optlib.retrieval.scoring import KeyScorer, int8_available
from optlib.retrieval.topp import Selection, select, sigmoid


def test_float32_scorer_is_select_on_exact_logits():
    keys, q, hot = synthetic_index(5000, 32, seed=1)
    idx, aff = KeyScorer(keys).retrieve(q, Selection("top_p", 0.95))
    ref_idx, ref_aff = select(keys @ q, Selection("top_p", 0.95))
    assert idx.tolist() == ref_idx.tolist() and np.allclose(aff, ref_aff)
    assert sorted(idx.tolist()) == hot.tolist()


@pytest.mark.skipif(not int8_available(), reason="torch without fbgemm")
@pytest.mark.parametrize(
    "sel", [Selection("top_p", 0.95), Selection("top_k", 7), Selection("threshold", 0.5)]
)
def test_int8_matches_float32_and_rescores_exactly(sel):
    keys, q, _ = synthetic_index(50_000, 64, seed=2)
    a_idx, a_aff = KeyScorer(keys, "float32").retrieve(q, sel)
    b_idx, b_aff = KeyScorer(keys, "int8").retrieve(q, sel)
    assert set(a_idx.tolist()) == set(b_idx.tolist())
    assert np.allclose(b_aff, sigmoid(keys[b_idx] @ q), atol=1e-6)  # exact float32 affinities
    approx = KeyScorer(keys, "int8").logits(q)
    assert np.max(np.abs(approx - keys @ q)) < 0.2


def test_bad_scorer_input():
    keys = np.zeros((4, 8), np.float32)
    with pytest.raises(InvalidInputError, match="backend"):
        KeyScorer(keys, "float16")
    with pytest.raises(InvalidInputError, match="matrix"):
        KeyScorer(np.zeros(8, np.float32))
    with pytest.raises(InvalidInputError, match="dims"):
        KeyScorer(keys).logits(np.zeros(3, np.float32))
