"""Export/import of one option as a portable file; truncated or tampered files are refused."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest

from optlib.core.errors import IntegrityError, NotFoundError
from optlib.library import OptionLibrary
from optlib.library.tensors import sha256_hex

from .conftest import snapshot


def test_round_trip_into_a_fresh_library(filled, tmp_path):
    out = tmp_path / "wood.optlib"
    with OptionLibrary.open(filled) as src:
        src.export("get_wood@2", out)
        orig, weights = src.get("get_wood@2"), src.weights("get_wood@2")
    with OptionLibrary.open(tmp_path / "other.db") as dst:
        rec = dst.import_(out)
        # a new name keeps its version number
        assert rec.ref == "get_wood@2" and dst.get("get_wood").ref == "get_wood@2"
        for field in ("env", "kind", "description", "tags", "initiation", "metadata"):
            assert getattr(rec, field) == getattr(orig, field)
        got = dst.weights(rec.ref)
        for k in weights:
            np.testing.assert_array_equal(got[k], weights[k])
        lin = dst.lineage(rec.ref)
        assert lin["lineage"]["parents"] == ["get_wood@1"] and lin["lineage"]["steps"] == 500
        assert lin["lineage"]["run_id"] is None and lin["lineage"]["source_run_id"] == 1
        assert lin["lineage"]["imported_from"]["created_at"] == orig.created_at
        assert lin["parents"][0]["missing"]  # get_wood@1 is not in the new library
        # importing again lands as the next version
        assert dst.import_(out).ref == "get_wood@3"


def test_import_into_same_library_is_new_version(filled, tmp_path):
    out = tmp_path / "plank.zip"
    with OptionLibrary.open(filled) as lib:
        lib.export("make_plank", out)
        assert lib.import_(out).ref == "make_plank@2"
        assert lib.lineage("make_plank@2")["lineage"]["parents"] == ["get_wood@1", "get_wood@2"]


def test_export_to_file_object_and_no_weights(filled):
    buf = io.BytesIO()
    with OptionLibrary.open(filled) as lib:
        lib.export("pickup_mug", buf)
        buf.seek(0)
        assert lib.import_(buf).ref == "pickup_mug@2"
        assert not lib.has_weights("pickup_mug@2")


def _rewrite(path, member, transform):
    with zipfile.ZipFile(path) as zf:
        items = {n: zf.read(n) for n in zf.namelist()}
    items[member] = transform(items[member])
    with zipfile.ZipFile(path, "w") as zf:
        for n, data in items.items():
            zf.writestr(n, data)


@pytest.fixture
def exported(filled, tmp_path):
    out = tmp_path / "x.zip"
    with OptionLibrary.open(filled) as lib:
        lib.export("get_wood@2", out)
    return out


def _flip_last_weight_byte(data: bytes) -> bytes:
    return data[:-1] + bytes([data[-1] ^ 1])


def _edit_manifest(data: bytes) -> bytes:
    m = json.loads(data)
    m["option"]["kind"] = "teleport"
    return json.dumps(m).encode()


def _edit_manifest_and_checksum(path):
    # A forger who also fixes manifest.sha256 still cannot change the weights unnoticed.
    _rewrite(path, "weights.safetensors", _flip_last_weight_byte)


@pytest.mark.parametrize(
    ("damage", "match"),
    [
        (lambda p: p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2]), "truncated"),
        (lambda p: p.write_bytes(p.read_bytes()[:-30]), "truncated"),
        (lambda p: p.write_bytes(b"not a zip at all"), "truncated"),
        (lambda p: _rewrite(p, "weights.safetensors", _flip_last_weight_byte), "checksum"),
        (lambda p: _rewrite(p, "manifest.json", _edit_manifest), "manifest checksum"),
        (
            lambda p: (
                _rewrite(p, "manifest.json", _edit_manifest),
                _rewrite(p, "manifest.sha256", lambda _: "0" * 64),
            ),
            "manifest checksum",
        ),
    ],
)
def test_damaged_files_are_refused_and_change_nothing(filled, exported, damage, match):
    damage(exported)
    before = snapshot(filled)
    with OptionLibrary.open(filled) as lib, pytest.raises(IntegrityError, match=match):
        lib.import_(exported)
    assert snapshot(filled) == before


def test_forged_manifest_with_matching_checksum_still_checks_weights(filled, exported):
    with zipfile.ZipFile(exported) as zf:
        m = json.loads(zf.read("manifest.json"))
    m["weights"]["sha256"] = "0" * 64
    body = json.dumps(m).encode()
    _rewrite(exported, "manifest.json", lambda _: body)
    _rewrite(exported, "manifest.sha256", lambda _: sha256_hex(body).encode())
    with OptionLibrary.open(filled) as lib, pytest.raises(IntegrityError, match="checksum"):
        lib.import_(exported)


def test_missing_export_file(lib, tmp_path):
    with pytest.raises(NotFoundError, match="does not exist"):
        lib.import_(tmp_path / "nope.zip")


def test_an_export_gets_the_mode_a_plain_write_would_give(filled, tmp_path):
    # before: always 0600 (mkstemp's), and --force turned a shared 0644 file into 0600
    import os
    import stat

    out = tmp_path / "wood.optlib"
    old = os.umask(0o022)
    try:
        with OptionLibrary.open(filled) as lib:
            lib.export("get_wood", out)
            assert stat.S_IMODE(out.stat().st_mode) == 0o644
            out.chmod(0o640)
            lib.export("get_wood", out)  # replaces it (the CLI asks for --force first)
            assert stat.S_IMODE(out.stat().st_mode) == 0o640  # the replaced file's own
    finally:
        os.umask(old)
