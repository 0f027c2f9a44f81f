"""Scoring one query against many keys: the int8 backend returns the float32 backend's sets, its
logits are exact integer sums (the same bits on every CPU kernel) within the analytic bound."""

import ast
import os
import subprocess
import sys

import numpy as np
import pytest

from optlib.core.errors import InvalidInputError
from optlib.retrieval.bench import synthetic_index
from optlib.retrieval.scoring import KeyScorer, int8_error_bound, quantize_int8
from optlib.retrieval.topp import Selection, select, sigmoid


def _reference(keys: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """int8 logits from the definition, in numpy: int64 sums, then (acc * s_i) * t in float32;
    and the analytic per-key bound, from the same codes."""
    keys = keys.astype(np.float32)
    s = np.abs(keys).max(axis=1) / np.float32(127)
    c = np.clip(np.rint(keys / np.where(s > 0, s, 1)[:, None]), -127, 127).astype(np.int64)
    t = np.abs(q).max() / np.float32(127)
    r = np.clip(np.rint(q / t), -127, 127).astype(np.int64)
    logits = ((c @ r).astype(np.float32) * s) * np.float32(t)
    # k.q - k^.q^ = (k - k^).q + k^.(q - q^): each rounding at most half a step (+2^-16 for
    # the float32 division), then three float32 roundings of |acc| <= 127 ||c||_1
    l1 = np.abs(c).sum(axis=1).astype(np.float64)
    s64, t64 = s.astype(np.float64), float(t)
    h = 0.5 + 2.0**-16
    bound = (
        h * s64 * (np.abs(q.astype(np.float64)).sum() + t64 * l1) + 2.0**-22 * 127 * s64 * t64 * l1
    )
    return logits, bound


def test_float32_scorer_is_select_on_exact_logits():
    keys, q, hot = synthetic_index(5000, 32, seed=1)
    idx, aff = KeyScorer(keys).retrieve(q, Selection("top_p", 0.95))
    ref_idx, ref_aff = select(keys @ q, Selection("top_p", 0.95))
    assert idx.tolist() == ref_idx.tolist() and np.allclose(aff, ref_aff)
    assert sorted(idx.tolist()) == hot.tolist()


@pytest.mark.parametrize(
    "sel", [Selection("top_p", 0.95), Selection("top_k", 7), Selection("threshold", 0.5)]
)
def test_int8_matches_float32_and_rescores_exactly(sel):
    keys, q, _ = synthetic_index(50_000, 64, seed=2)
    scorer = KeyScorer(keys, "int8")
    a_idx, a_aff = KeyScorer(keys, "float32").retrieve(q, sel)
    b_idx, b_aff = scorer.retrieve(q, sel)
    assert set(a_idx.tolist()) == set(b_idx.tolist())
    assert np.allclose(b_aff, sigmoid(keys[b_idx] @ q), atol=1e-6)  # exact float32 affinities
    err = np.abs(scorer.logits(q) - keys.astype(np.float64) @ q.astype(np.float64))
    _, bound = _reference(keys, q)
    assert np.all(err <= bound)  # the guarantee, key by key
    assert np.allclose(scorer.error_bound(q), bound, rtol=1e-12)
    # on these keys: max error ~0.1 (was 2.84 with fbgemm on this CPU), bound <= 0.51
    assert err.max() < 0.15 and bound.max() < 0.52


def test_int8_logits_are_exact_integer_sums():
    rng = np.random.default_rng(3)
    keys = rng.standard_normal((3001, 48)).astype(np.float32) * rng.gamma(1.0, 1.0, (3001, 1))
    keys[7] = 0.0  # an all-zero key: scale 0, logit 0
    q = rng.standard_normal(48).astype(np.float32)
    ref, bound = _reference(keys, q)
    scorer = KeyScorer(keys, "int8")
    got = [scorer.logits(q), scorer.logits(q), KeyScorer(keys, "int8").logits(q)]  # repeats
    for g in got:
        assert g.dtype == np.float32 and np.array_equal(g.view(np.int32), ref.view(np.int32))
    assert got[-1][7] == 0.0
    assert np.all(np.abs(ref - keys.astype(np.float64) @ q.astype(np.float64)) <= bound)


def test_int8_same_bits_on_every_cpu_kernel_here():
    """numkong picks a kernel per CPU (AVX2 'haswell', AVX-512 'skylake', VNNI 'icelake', AMX
    ...); force each one this CPU has, and the portable C one, and compare with numpy."""
    import numkong as nk

    keys, q, _ = synthetic_index(20_000, 64, seed=4)
    keys[0] = 10.0  # extreme codes: +-127 in every dim, against +-127 in every dim below
    keys[1, ::2], keys[1, 1::2] = 10.0, -10.0
    queries = [q, np.where(np.arange(64) % 3 == 0, -1.0, 1.0).astype(np.float32)]
    refs = [_reference(keys, qq)[0] for qq in queries]
    have = [k for k, v in nk.get_capabilities().items() if v and k != "serial"]
    seen = []
    try:
        for keep in [*have, None]:
            for k in have:
                (nk.enable_capability if k == keep else nk.disable_capability)(k)
            scorer = KeyScorer(keys, "int8")
            for qq, ref in zip(queries, refs, strict=True):
                got = scorer.logits(qq)
                assert np.array_equal(got.view(np.int32), ref.view(np.int32)), keep
            seen.append(keep or "serial")
    finally:
        for k in have:
            nk.enable_capability(k)
    assert "serial" in seen and len(seen) == len(have) + 1


_FIGURES = """
import hashlib, sys
import numpy as np
import numkong as nk
from optlib.retrieval.bench import synthetic_index
from optlib.retrieval.scoring import KeyScorer
from optlib.retrieval.topp import Selection

def figures():
    keys, q, _ = synthetic_index(30_000, 64, seed=5)
    s = KeyScorer(keys, "int8")
    idx, aff = s.retrieve(q, Selection("top_p", 0.95))
    return s.kernel, [hashlib.sha256(s.logits(q).tobytes()).hexdigest(), idx.tolist(), aff.tolist()]

if __name__ == "__main__":  # numkong's AVX2 kernels only
    for k, v in nk.get_capabilities().items():
        if v and k not in ("serial", "haswell"):
            nk.disable_capability(k)
    print(repr(figures()))
"""


def test_int8_same_figures_as_on_an_avx2_only_cpu():
    """An AVX2-only CPU, as far as the libraries can tell: numkong's, torch's
    (ATEN_CPU_CAPABILITY), numpy's (NPY_DISABLE_CPU_FEATURES) and OpenBLAS's AVX2 kernels give
    the figures of this CPU's own: the same logits (digest), retrieved set, exact affinities."""
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as cpu
    except ImportError:  # numpy 1.x
        from numpy.core._multiarray_umath import __cpu_features__ as cpu

    if not cpu.get("AVX2"):
        pytest.skip("not an AVX2 CPU")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ATEN_", "NPY_D"))}
    env.update(ATEN_CPU_CAPABILITY="avx2", OPENBLAS_CORETYPE="Haswell")
    if cpu.get("X86_V4"):  # numpy's AVX-512 loops off
        env["NPY_DISABLE_CPU_FEATURES"] = "X86_V4"
    proc = subprocess.run(
        [sys.executable, "-c", _FIGURES], env=env, capture_output=True, text=True, check=False
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    kernel, figures = ast.literal_eval(proc.stdout)
    ns: dict = {}
    exec(_FIGURES, ns)  # noqa: S102 - the same code, in this process, on this CPU's kernels
    here_kernel, here = ns["figures"]()
    assert "haswell" in kernel and figures == here, (kernel, here_kernel)


def test_quantize_int8_rounds_to_half_a_step():
    rng = np.random.default_rng(6)
    x = rng.standard_normal((500, 33)).astype(np.float32) * 3
    x[0] = 0.0
    c, s = quantize_int8(x)
    assert c.dtype == np.int8 and s.dtype == np.float32 and s[0] == 0 and not c[0].any()
    assert np.abs(c).max(axis=1)[1:].min() == 127 and np.abs(c).max() == 127
    assert np.all(np.abs(x - s[:, None] * c) <= s[:, None] * (0.5 + 2.0**-16))
    cq, t = quantize_int8(x[1])
    assert np.array_equal(cq, c[1]) and t == s[1]


def test_error_bound_is_the_closed_form():
    keys, q, _ = synthetic_index(1000, 16, seed=7)
    c, s = quantize_int8(keys)
    l1 = np.abs(c.astype(np.int64)).sum(axis=1)
    assert np.array_equal(KeyScorer(keys, "int8").error_bound(q), int8_error_bound(s, l1, q))
    with pytest.raises(InvalidInputError, match="int8"):
        KeyScorer(keys).error_bound(q)


def test_bad_scorer_input():
    keys = np.zeros((4, 8), np.float32)
    with pytest.raises(InvalidInputError, match="backend"):
        KeyScorer(keys, "float16")
    with pytest.raises(InvalidInputError, match="matrix"):
        KeyScorer(np.zeros(8, np.float32))
    with pytest.raises(InvalidInputError, match="dims"):
        KeyScorer(keys).logits(np.zeros(3, np.float32))


def test_bad_int8_input():
    keys = np.ones((4, 8), np.float32)
    with pytest.raises(InvalidInputError, match="finite"):
        KeyScorer(np.full((4, 8), np.nan, np.float32), "int8")
    with pytest.raises(InvalidInputError, match="finite"):
        KeyScorer(keys, "int8").logits(np.full(8, np.inf, np.float32))
    with pytest.raises(InvalidInputError, match="dims"):
        KeyScorer(keys, "int8").retrieve(np.zeros(3, np.float32), Selection("top_k", 1))
