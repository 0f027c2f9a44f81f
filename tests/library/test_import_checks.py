"""What an import refuses beyond damage: a corrupt deflate stream, and manifests whose checksum
was recomputed over nonsense (unknown fields, impossible spaces, unknown vocabularies)."""

from __future__ import annotations

import json
import zipfile

import pytest

from optlib.cli.main import main
from optlib.core.errors import IntegrityError, InvalidInputError
from optlib.library import OptionLibrary
from optlib.library.tensors import sha256_hex

from .conftest import snapshot


def _one_line_exit_2(capsys, *args) -> str:
    rc = main(list(args))
    _, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("optlib: error: "), err
    return lines[0]


def _forge(path, edit) -> None:
    """Edit the manifest and recompute its checksum (what a forger or a buggy tool does)."""
    with zipfile.ZipFile(path) as zf:
        items = {n: zf.read(n) for n in zf.namelist()}
    m = json.loads(items["manifest.json"])
    edit(m)
    body = json.dumps(m).encode()
    items["manifest.json"], items["manifest.sha256"] = body, sha256_hex(body).encode()
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for n, data in items.items():
            zf.writestr(n, data)


@pytest.fixture
def scripted(tmp_path):
    """A library with a real CraftWorld option (as `optlib init` makes it) and its export."""
    db, out = tmp_path / "src.db", tmp_path / "wood.optlib"
    with OptionLibrary.open(db) as lib:
        lib.add(
            "get_wood",
            env="craftworld",
            kind="scripted",
            action_space={"type": "Discrete", "n": 5},
            initiation={"type": "reachable", "kind": "wood"},
            termination={"type": "used", "kind": "wood"},
        )
        lib.export("get_wood", out)
    return db, out


def test_a_flipped_byte_in_the_deflated_manifest_is_a_clean_refusal(capsys, scripted, tmp_path):
    db, out = scripted
    data = bytearray(out.read_bytes())
    data[100] ^= 0xFF  # inside manifest.json's deflate stream: zlib fails before the CRC check
    out.write_bytes(bytes(data))
    before = snapshot(db)
    with OptionLibrary.open(db) as lib, pytest.raises(IntegrityError, match="truncated or corrupt"):
        lib.import_(out)
    line = _one_line_exit_2(capsys, "import", str(out), "--db", str(db))
    assert "not a readable optlib export (truncated or corrupt: " in line
    assert snapshot(db) == before


def test_a_corrupt_deflated_weights_blob_is_a_clean_refusal(filled, tmp_path):
    out = tmp_path / "w.optlib"
    with OptionLibrary.open(filled) as lib:
        lib.export("get_wood@2", out)
    with zipfile.ZipFile(out) as zf:
        info = zf.getinfo("weights.safetensors")
    data = bytearray(out.read_bytes())
    start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    for i in range(start, start + info.compress_size):
        data[i] ^= 0x55  # every byte of the weights' deflate stream
    out.write_bytes(bytes(data))
    with (
        OptionLibrary.open(filled) as lib,
        pytest.raises(IntegrityError, match="truncated or corrupt"),
    ):
        lib.import_(out)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda m: m["option"].update(colour="red"), "unknown field 'colour' in the option record"),
        (lambda m: m.update(signed_by="me"), "unknown field 'signed_by' in the manifest"),
        (
            lambda m: m["option"].update(action_space={"type": "Box"}),
            "action_space: a Box space needs shape",
        ),
        (
            lambda m: m["option"].update(action_space={"type": "Tuple"}),
            "action_space: unknown type 'Tuple'",
        ),
        (
            lambda m: m["option"].update(action_space={"type": "Discrete", "n": 0}),
            "action_space: n must be",
        ),
        (
            lambda m: m["option"].update(kind="neural"),
            "kind 'neural' but the export has no weights",
        ),
        (lambda m: m["option"].update(initiation={"type": 5}), "initiation: type must be a name"),
        # before: a KeyError from deep in import_
        (lambda m: m["option"].pop("version"), "the option record has no version"),
        (lambda m: m["option"].update(version="2"), "the option record has no version"),
        # before: read as format version 1 (True == 1)
        (lambda m: m.update(format_version=True), "has export format version True"),
        (lambda m: m["option"].update(description="\udc80"), "lone surrogate"),
        (lambda m: m["option"].update(env="CraftWorld"), "write 'craftworld'"),
    ],
)
def test_nonsense_manifests_are_refused_by_the_library(scripted, edit, match):
    db, out = scripted
    _forge(out, edit)
    before = snapshot(db)
    with (
        OptionLibrary.open(db) as lib,
        pytest.raises((IntegrityError, InvalidInputError), match=match),
    ):
        lib.import_(out)
    assert snapshot(db) == before


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (
            lambda m: m["option"].update(initiation={"type": "nonsense"}),
            "unknown initiation type 'nonsense' for craftworld",
        ),
        (
            lambda m: m["option"].update(termination={"type": "nonsense"}),
            "unknown termination type 'nonsense'",
        ),
        (
            lambda m: m["option"].update(abstraction="weird"),
            "unknown abstraction 'weird' (one of none, held-object",
        ),
        (
            lambda m: m["option"].update(abstraction_params={"radius": 2}),
            "abstraction_params: abstraction 'none' takes no params",
        ),
        (lambda m: m["option"].update(bogus=1), "unknown field 'bogus'"),
        (lambda m: m["option"].update(kind="neural"), "no weights"),
    ],
)
def test_import_command_refuses_nonsense_in_one_line(capsys, scripted, edit, match):
    db, out = scripted
    _forge(out, edit)
    before = snapshot(db)
    assert match in _one_line_exit_2(capsys, "import", str(out), "--db", str(db))
    assert snapshot(db) == before


def test_a_neural_export_with_learnt_conditions_still_imports(capsys, filled, tmp_path):
    out, dst = tmp_path / "n.optlib", tmp_path / "dst.db"
    OptionLibrary.open(dst).close()
    with OptionLibrary.open(filled) as lib:
        lib.export("get_wood@2", out)
    cond = {"type": "conjunction", "literals": [{"dim": 3, "value": 1, "name": "x"}]}
    _forge(
        out,
        lambda m: m["option"].update(initiation=cond, action_space={"type": "discrete", "n": 5}),
    )
    assert main(["import", str(out), "--db", str(dst)]) == 0
    _forge(out, lambda m: m["option"].update(initiation={"type": "reachable"}))
    assert "unknown initiation type 'reachable' for neural options" in _one_line_exit_2(
        capsys, "import", str(out), "--db", str(dst)
    )


@pytest.mark.parametrize("nbytes", [1, True, "12"])
def test_a_weights_size_that_is_not_the_blobs_is_refused(capsys, filled, tmp_path, nbytes):
    out, dst = tmp_path / "n.optlib", tmp_path / "dst.db"
    OptionLibrary.open(dst).close()
    with OptionLibrary.open(filled) as lib:
        lib.export("get_wood@2", out)
    _forge(out, lambda m: m["weights"].update(nbytes=nbytes))
    before = snapshot(dst)
    line = _one_line_exit_2(capsys, "import", str(out), "--db", str(dst))
    assert "the manifest says the weights are" in line and "the file holds" in line
    assert snapshot(dst) == before


def test_the_python_api_refuses_impossible_action_spaces(lib):
    with pytest.raises(InvalidInputError, match="a Box space needs shape"):
        lib.add("x", env="e", kind="scripted", action_space={"type": "Box"})
    with pytest.raises(InvalidInputError, match="literal's value must be 0 or 1"):
        lib.add(
            "x",
            env="e",
            kind="neural",
            initiation={"type": "conjunction", "literals": [{"dim": 0, "value": 2}]},
        )
    assert lib.count() == 0
    lib.add("x", env="e", kind="scripted", action_space={"type": "Box", "shape": [3], "low": 0})


@pytest.mark.parametrize(
    ("metadata", "match"),
    [
        ({"max_steps": "x"}, "metadata max_steps must be an integer"),
        ({"max_steps": 0}, "metadata max_steps must be an integer"),
        ({"temperature": -1}, "metadata temperature must be a finite number > 0"),
        ({"greedy": "x"}, "metadata greedy must be true or false"),
        ({"back_moves": 5}, "metadata back_moves must be a list"),
        ({"move_offsets": [[0]]}, "metadata move_offsets must be a list of [dy, dx]"),
        ({"lift": {"rows": 2}}, "metadata lift must be a table"),
        ({"architecture": 5}, "metadata architecture must be a table"),
    ],
)
def test_a_neural_option_with_metadata_a_load_cannot_read_is_refused(
    capsys, filled, tmp_path, metadata, match
):
    # before: imported and passed `optlib check`; `optlib train` on it then died in a
    # ValueError or AttributeError traceback
    out = tmp_path / "n.optlib"
    with OptionLibrary.open(filled) as lib:
        lib.export("get_wood@2", out)
    _forge(out, lambda m: m["option"].update(name="forged", metadata=metadata))
    before = snapshot(filled)
    assert match in _one_line_exit_2(capsys, "import", str(out), "--db", str(filled))
    assert snapshot(filled) == before
    # the store alone takes it (it does not know what a neural option reads): check finds it
    with OptionLibrary.open(filled) as lib:
        lib.import_(out)
    line = _one_line_exit_2(capsys, "check", "--db", str(filled))
    assert "option 'forged@2': " in line and match in line


def test_an_option_at_the_largest_version_refuses_a_next_one_in_one_line(scripted):
    # before: an import at version 2**63 - 1 was kept, and every later import or add of the
    # name failed on "Python int too large to convert to SQLite INTEGER"
    db, out = scripted
    _forge(out, lambda m: m["option"].update(version=2**63 - 1))
    with OptionLibrary.open(db) as lib:
        name = lib.import_(out).name
        before = snapshot(db)
        with pytest.raises(InvalidInputError, match="the largest a library holds"):
            lib.add(name, env="craftworld", kind="scripted")
    assert snapshot(db) == before
