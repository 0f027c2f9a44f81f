"""Weights: safetensors + sha256, verified on load, NaN refused, corruption detected."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

from optlib.core.errors import IntegrityError, InvalidInputError, NotFoundError
from optlib.library import OptionLibrary

from .conftest import snapshot


def test_round_trip_keeps_dtype_shape_and_values(lib):
    rng = np.random.default_rng(0)
    w = {
        "a": rng.standard_normal((5, 3)).astype(np.float32),
        "b": rng.integers(0, 9, size=(4,)).astype(np.int64),
        "c": np.asarray([True, False]),
        "d": rng.standard_normal((2, 2)).astype(">f8"),  # big-endian input is stored LE
    }
    rec = lib.add("opt", env="e", kind="neural", weights=w)
    assert lib.has_weights(rec.ref)
    out = lib.weights("opt")
    assert list(out) == list(w)
    for k in w:
        np.testing.assert_array_equal(out[k], w[k])
    assert out["a"].dtype == np.float32 and out["b"].dtype == np.int64
    info = lib.weights_info("opt")
    assert (
        info["tensors"]["a"] == {"dtype": "float32", "shape": [5, 3]} and len(info["sha256"]) == 64
    )


def test_option_without_weights(lib):
    lib.add("plain", env="e", kind="scripted")
    assert not lib.has_weights("plain")
    with pytest.raises(NotFoundError, match="no weights"):
        lib.weights("plain")


@pytest.mark.parametrize(
    "weights",
    [
        {"w": np.array([1.0, np.nan])},
        {"w": np.array([np.inf])},
        {"w": np.array(["a", "b"])},
        {"w": np.array([object()], dtype=object)},
        {"": np.zeros(2)},
        {},
        [np.zeros(2)],
    ],
)
def test_bad_weights_write_nothing(lib, weights):
    with pytest.raises(InvalidInputError, match="weights"):
        lib.add("opt", env="e", kind="neural", weights=weights)
    assert lib.count() == 0


def _tamper(path, sql, *params):
    """Simulate on-disk corruption behind the store's back (the triggers forbid updates)."""
    conn = sqlite3.connect(path)
    conn.execute("DROP TRIGGER weights_immutable")
    conn.execute(sql, params)
    conn.commit()
    conn.close()


def test_corrupt_blob_fails_checksum(filled):
    _tamper(filled, "UPDATE weights SET data = substr(data, 1, length(data) - 1) || x'00'")
    with OptionLibrary.open(filled) as lib, pytest.raises(IntegrityError, match="checksum"):
        lib.weights("get_wood@2")


def test_manifest_shape_mismatch_is_caught(filled):
    _tamper(
        filled,
        "UPDATE weights SET tensors = ? WHERE option_id = 2",
        '{"pi.w": {"dtype": "float32", "shape": [4, 3]}, "pi.b": {"dtype": "float64", "shape": [4]}}',
    )
    with OptionLibrary.open(filled) as lib, pytest.raises(IntegrityError, match="pi.w"):
        lib.weights("get_wood@2")


def test_reading_corrupt_weights_changes_nothing(filled):
    _tamper(filled, "UPDATE weights SET sha256 = 'deadbeef'")
    before = snapshot(filled)
    with OptionLibrary.open(filled) as lib, pytest.raises(IntegrityError):
        lib.weights("make_plank")
    assert snapshot(filled) == before


def test_torch_tensors_are_accepted(lib):
    import torch

    w = {"fc.weight": torch.arange(6, dtype=torch.float32).reshape(2, 3).requires_grad_()}
    lib.add("t", env="e", kind="neural", weights=w)
    got = lib.weights("t")["fc.weight"]
    assert got.dtype == np.float32 and got.tolist() == [[0, 1, 2], [3, 4, 5]]
