"""Run artifacts are stored compactly (0/1 bit-packed, small whole numbers as uint8) and read
back identically; the manifest names the encoding; a foreign encoding is refused."""

from __future__ import annotations

import hashlib
import json
import sqlite3

import numpy as np
import pytest

from optlib.core.errors import IntegrityError, InvalidInputError
from optlib.library import OptionLibrary
from optlib.library import tensors as T


def _roundtrip(arrays: dict) -> tuple[dict, dict, int]:
    data, sha, manifest = T.encode(arrays, what="t", compact=True)
    return T.decode(data, sha, manifest, what="t"), manifest, len(data)


@pytest.mark.parametrize(
    ("array", "encoding"),
    [
        ((np.random.default_rng(0).random((300, 70)) > 0.7).astype(np.float32), "bits"),
        ((np.random.default_rng(1).random(5000) > 0.5), "bits"),
        (np.random.default_rng(2).integers(0, 2, 4097).astype(np.int64), "bits"),
        (np.random.default_rng(3).integers(0, 2, (33, 65)).astype(np.uint8), "bits"),
        (np.random.default_rng(4).integers(0, 256, 3000).astype(np.int64), "uint8"),
        (np.random.default_rng(5).integers(0, 200, (40, 40)).astype(np.float64), "uint8"),
        (np.zeros((64, 64), np.float16), "bits"),
        (np.random.default_rng(6).standard_normal((64, 64)).astype(np.float32), None),
        (np.random.default_rng(7).integers(-3, 3, 5000), None),
        (np.full(5000, 300.0), None),
        (np.concatenate([np.zeros(4999, np.float32), np.array([-0.0], np.float32)]), None),
        (np.ones(10, np.float32), None),  # small: stored as it is
        (np.zeros((0, 2091), np.float32), None),
    ],
)
def test_compact_roundtrip_is_exact(array, encoding):
    back, manifest, _ = _roundtrip({"x": array})
    assert manifest["x"].get("encoding") == encoding
    assert manifest["x"]["dtype"] == str(array.dtype) and manifest["x"]["shape"] == list(
        array.shape
    )
    assert back["x"].dtype == array.dtype and back["x"].shape == array.shape
    assert back["x"].tobytes() == array.tobytes()  # bit for bit (-0.0 included)


def test_observations_shrink_32x():
    obs = (np.random.default_rng(0).random((2064, 2091)) > 0.9).astype(np.float32)
    _, _, packed = _roundtrip({"start_obs": obs})
    plain = len(T.encode({"start_obs": obs}, what="t")[0])
    assert plain > 17_000_000 and packed < plain / 30


def test_run_artifacts_are_compact_and_verified(db_file):
    obs = (np.random.default_rng(0).random((500, 2091)) > 0.9).astype(np.float32)
    with OptionLibrary.open(db_file) as lib:
        rid = lib.add_run(
            kind="train",
            env="craftworld",
            task="plank",
            config={},
            artifacts={"base_segments": {"start_obs": obs, "lengths": np.arange(500)}},
        )
        nbytes = lib.conn.execute("SELECT nbytes FROM run_artifacts").fetchone()[0]
        assert nbytes < obs.nbytes / 20
        back = lib.run_artifact(rid, "base_segments")
        assert back["start_obs"].tobytes() == obs.tobytes()
        assert back["lengths"].dtype == np.int64 and list(back["lengths"]) == list(range(500))
        assert lib.verify() == []
    # option weights are never re-encoded: an export stays readable by any optlib
    with OptionLibrary.open(db_file) as lib:
        lib.add("w", env="craftworld", kind="neural", weights={"m": np.zeros((64, 64))})
        assert "encoding" not in lib.weights_info("w")["tensors"]["m"]


def _blob(manifest: dict, arrays: dict) -> tuple[bytes, str]:
    from safetensors.numpy import save

    data = save(arrays)
    return data, hashlib.sha256(data).hexdigest()


@pytest.mark.parametrize(
    ("manifest", "match"),
    [
        ({"x": {"dtype": "float32", "shape": [4000], "encoding": "zstd"}}, "unknown encoding"),
        ({"x": {"dtype": "float32", "shape": [4001], "encoding": "bits"}}, "should be uint8"),
        ({"x": {"dtype": "float32", "shape": [10**12], "encoding": "bits"}}, "should be uint8"),
        ({"x": {"dtype": "object", "shape": [500]}}, "unknown dtype"),
        ({"x": {"dtype": "uint8", "shape": "500"}}, "malformed shape"),
        ({"x": {"dtype": "uint8", "shape": [-500]}}, "malformed shape"),
        ({"x": {"dtype": "uint8", "shape": [True]}}, "malformed shape"),
        ({"x": ["uint8", [500]]}, "malformed"),
        ([["x", "uint8"]], "not a non-empty mapping"),
        ({}, "not a non-empty mapping"),
    ],
)
def test_foreign_manifests_are_refused(manifest, match):
    data, sha = _blob(manifest, {"x": np.zeros(500, np.uint8)})
    with pytest.raises(IntegrityError, match=match):
        T.decode(data, sha, manifest, what="t")


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_nan_is_refused_on_write_and_on_read(value, db_file):
    w = np.ones((3, 3), np.float32)
    w[1, 1] = value
    with pytest.raises(InvalidInputError, match="NaN or inf"):
        T.encode({"w": w})
    # a blob written by someone else, with a checksum that matches
    data, sha = _blob({}, {"w": w})
    with pytest.raises(IntegrityError, match="NaN or inf"):
        T.decode(data, sha, {"w": {"dtype": "float32", "shape": [3, 3]}}, what="t")
    with OptionLibrary.open(db_file) as lib:
        lib.add("a", env="e", kind="neural", weights={"w": np.ones((3, 3), np.float32)})
    conn = sqlite3.connect(db_file)
    conn.execute("DROP TRIGGER weights_immutable")
    conn.execute("UPDATE weights SET data = ?, sha256 = ?", (data, sha))
    conn.commit()
    conn.close()
    with OptionLibrary.open(db_file, readonly=True) as lib:
        with pytest.raises(IntegrityError, match="NaN or inf"):
            lib.weights("a")
        problems = lib.verify()
    assert len(problems) == 1 and "NaN or inf" in problems[0]
    assert json.loads(json.dumps(problems))  # plain text, one line each
