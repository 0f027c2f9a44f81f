"""Hostile and careless input to the library commands, as a table-driven sweep.

Each class of bad input is a table of command lines run through the real CLI entry point
(``optlib.cli.main.main``, exactly what the ``optlib`` script runs) and counted: tried, clean
exit 2 (one ``optlib: error:`` line, no traceback), tracebacks, hangs, accepted (exit 0 where a
refusal was due), other exits, and refusals that changed the case's files anyway. A class runs
in a child process (this file as a script), each case in a fresh folder with a SIGALRM
deadline, and the child itself under a subprocess timeout, so a hang is counted, never waited
for. Files are real: libraries made by ``optlib init``, really corrupted (garbage or zeros
written over pages), real FIFOs, devices and symlink loops.

``python tests/cli/test_bad_input_library.py`` prints the counts of every class.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import signal
import sqlite3
import stat
import subprocess
import sys
import tempfile
import time
import traceback
import zipfile
from collections.abc import Callable
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import dataclass, field
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the shared harness, also as a script
import sweep  # noqa: E402
from sweep import Counts, Hang  # noqa: E402

HUGE = "99999999999999999999"  # beyond int64
# A refusal takes well under a second; past this a case is a hang.
CASE_SECONDS = float(os.environ.get("OPTLIB_SWEEP_CASE_SECONDS", "30"))
PAGE = 4096  # SQLite's default page size (optlib does not change it)


@dataclass
class Case:
    argv: list[str]
    """The command line after ``optlib``; ``{tmp}`` is the case's own folder (also its cwd)."""
    setup: Callable[[Path], None] | None = None
    """Makes the case's files before the run (a refusal must leave them as they were)."""
    env: dict[str, str] = field(default_factory=dict)
    expect: str = "refuse"
    """``refuse``: exit 2, one error line, files unchanged; ``ok``: exit 0; ``either``: exit 0 or
    a clean refusal (a read of a damaged file that does not touch the damaged pages)."""
    check: Callable[[Path, str], str | None] | None = None
    """Another condition on the folder and stdout after the run: a message when it fails."""
    teardown: Callable[[Path], None] | None = None


# -- set-ups: libraries -------------------------------------------------------------------------

_TEMPLATE: dict[str, Path] = {}


def _template() -> Path:
    """One good library per child process (``optlib init`` + an option with weights and an
    option whose description carries terminal escapes), copied into each case."""
    if "lib" not in _TEMPLATE:
        import numpy as np

        from optlib.cli.main import main
        from optlib.library import OptionLibrary

        d = Path(tempfile.mkdtemp(prefix="sweep-template-"))
        with redirect_stdout(io.StringIO()):
            assert main(["init", "--db", str(d / "lib.db")]) == 0
        with OptionLibrary.open(d / "lib.db", create=False) as lib:
            lib.add(
                "wood2",
                env="craftworld",
                kind="neural",
                weights={"pi.w": np.arange(12, dtype=np.float32).reshape(3, 4)},
                lineage={"parents": ["get_wood@1"], "task": "plank"},
            )
            lib.add(
                "evil",
                env="craftworld",
                kind="scripted",
                description="\x1b[31mRED\x1b]0;pwned\x07\nsecond line \u202eevil",
                tags=["t\x1b[2J"],
            )
        _TEMPLATE["lib"] = d / "lib.db"
    return _TEMPLATE["lib"]


def good(d: Path) -> None:
    shutil.copy(_template(), d / "lib.db")


def _overwrite_page(d: Path, page: int, fill: str) -> None:
    path = d / "lib.db"
    n = path.stat().st_size // PAGE
    p = page if page > 0 else n + page + 1
    with open(path, "r+b") as fh:
        fh.seek((p - 1) * PAGE)
        fh.write(os.urandom(PAGE) if fill == "garbage" else bytes(PAGE))


def damaged(page: int, fill: str) -> Callable[[Path], None]:
    """A good library with garbage (random bytes) or zeros over one page (1-based; -1: last)."""

    def setup(d: Path) -> None:
        good(d)
        _overwrite_page(d, page, fill)

    setup.__name__ = f"damaged_{fill}_{page}"
    return setup


def zero_bytes(d: Path) -> None:
    (d / "lib.db").write_bytes(b"")


def tableless(d: Path) -> None:
    con = sqlite3.connect(d / "lib.db")
    con.execute("PRAGMA user_version = 0")
    con.execute("VACUUM")
    con.close()


def foreign(d: Path) -> None:
    con = sqlite3.connect(d / "lib.db")
    con.execute("CREATE TABLE customers (id INTEGER PRIMARY KEY, name TEXT)")
    con.commit()
    con.close()


def random_bytes(d: Path) -> None:
    (d / "lib.db").write_bytes(os.urandom(3 * PAGE))


def header_only(d: Path) -> None:
    (d / "lib.db").write_bytes(b"SQLite format 3\x00")


def text_file(d: Path) -> None:
    (d / "lib.db").write_text("name,version\nget_wood,1\n")


def newer(d: Path) -> None:
    good(d)
    from optlib.library import SCHEMA_VERSION

    con = sqlite3.connect(d / "lib.db")
    con.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 3}")
    con.close()


def older(d: Path) -> None:
    """A good library as the previous schema left it (the last migration not yet run)."""
    good(d)
    from optlib.library.schema import MIGRATION_NAMES

    con = sqlite3.connect(d / "lib.db")
    con.execute("DELETE FROM migrations WHERE name = ?", (MIGRATION_NAMES[-1],))
    con.execute(f"PRAGMA user_version = {len(MIGRATION_NAMES) - 1}")
    con.commit()
    con.close()


def edited_json(d: Path) -> None:
    """A library whose option row was edited by hand into JSON that is not JSON."""
    good(d)
    con = sqlite3.connect(d / "lib.db")
    con.execute("DROP TRIGGER options_immutable")
    con.execute("UPDATE options SET tags = '[not json', metadata = '7' WHERE name = 'get_wood'")
    con.commit()
    con.close()


def nan_weights_in_file(d: Path) -> None:
    """NaN written into a stored weights blob, its checksum updated to match (a forger's file)."""
    good(d)
    import numpy as np
    from safetensors.numpy import save

    data = save({"pi.w": np.full((3, 4), np.nan, dtype=np.float32)})
    con = sqlite3.connect(d / "lib.db")
    con.execute("DROP TRIGGER weights_immutable")
    con.execute(
        "UPDATE weights SET data = ?, sha256 = ?, nbytes = ?",
        (data, hashlib.sha256(data).hexdigest(), len(data)),
    )
    con.commit()
    con.close()


def fifo(d: Path) -> None:
    os.mkfifo(d / "lib.db")


def dir_db(d: Path) -> None:
    (d / "lib.db").mkdir()


def loop(d: Path) -> None:
    os.symlink(d / "b.db", d / "lib.db")
    os.symlink(d / "lib.db", d / "b.db")


def dangling(d: Path) -> None:
    os.symlink(d / "nowhere" / "x.db", d / "lib.db")


def loop_dir(d: Path) -> None:
    os.symlink(d / "loop2", d / "loop")
    os.symlink(d / "loop", d / "loop2")


def retired_evil(d: Path) -> None:
    """The good library with ``evil`` retired for a reason that holds terminal escapes."""
    from optlib.library import OptionLibrary

    good(d)
    with OptionLibrary.open(d / "lib.db") as lib:
        lib.retire("evil", reason="\x1b]52;c;cGF3bmVk\x07\x9b2J\u202e")


def both(*setups: Callable[[Path], None]) -> Callable[[Path], None]:
    def setup(d: Path) -> None:
        for s in setups:
            s(d)

    return setup


# -- read-only files: chattr +i as root (chmod does not stop root), chmod otherwise ------------


def _immutable(paths: list[Path], on: bool) -> bool:
    if os.geteuid() != 0:
        for p in paths:
            p.chmod((0o555 if p.is_dir() else 0o444) if on else (0o755 if p.is_dir() else 0o644))
        return True
    flag = "+i" if on else "-i"
    ok = True
    for p in paths:
        r = subprocess.run(["chattr", flag, str(p)], capture_output=True)
        ok = ok and r.returncode == 0
    return ok


def _chattr_works() -> bool:
    if os.geteuid() != 0:
        return True
    if shutil.which("chattr") is None:
        return False
    d = Path(tempfile.mkdtemp())
    try:
        f = d / "probe"
        f.write_bytes(b"x")
        works = _immutable([f], True)
        _immutable([f], False)
        return works
    finally:
        shutil.rmtree(d, ignore_errors=True)


def read_only(d: Path) -> None:
    """A good library (and an export file ``in.zip``), then file and folder made read-only."""
    _with_zip(good)(d)
    for side in d.glob("lib.db-*"):
        side.unlink()
    if not _immutable([d / "lib.db", d], True):
        raise RuntimeError("cannot make the library read-only here")


def undo_read_only(d: Path) -> None:
    _immutable([d / "lib.db", d], False)


# -- set-ups: export files ----------------------------------------------------------------------


def _manifest(weights: dict | None = None, **option) -> dict:
    opt = {
        "name": "imp",
        "version": 1,
        "env": "craftworld",
        # a neural option needs its weights (an export of one without them is refused)
        "kind": "neural" if weights is not None else "scripted",
        "description": "imported",
        "tags": [],
        "created_at": "then",
    }
    opt.update(option)
    return {
        "format": "optlib-option",
        "format_version": 1,
        "option": opt,
        "lineage": {"parents": []},
        "weights": weights,
        "exported_by": "sweep",
    }


def _weights_entry(data: bytes, tensors: dict) -> dict:
    return {
        "file": "weights.safetensors",
        "sha256": hashlib.sha256(data).hexdigest(),
        "nbytes": len(data),
        "tensors": tensors,
    }


def export_zip(
    manifest: dict | None = None,
    weights: bytes | None = None,
    *,
    body: bytes | None = None,
    extra: tuple[tuple[str, bytes], ...] = (),
    checksum: str | None = None,
) -> Callable[[Path], None]:
    """A set-up writing ``{tmp}/in.zip`` (and a good library) from these parts."""

    def setup(d: Path) -> None:
        good(d)
        b = body if body is not None else json.dumps(manifest or _manifest()).encode()
        with zipfile.ZipFile(d / "in.zip", "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("manifest.json", b)
            zf.writestr("manifest.sha256", checksum or hashlib.sha256(b).hexdigest())
            if weights is not None:
                zf.writestr("weights.safetensors", weights)
            for name, data in extra:
                zf.writestr(name, data)

    return setup


def nan_export(value: float) -> Callable[[Path], None]:
    import numpy as np
    from safetensors.numpy import save

    w = np.ones((4, 4), np.float32)
    w[1, 2] = value
    data = save({"w": w})
    entry = _weights_entry(data, {"w": {"dtype": "float32", "shape": [4, 4]}})
    return export_zip(_manifest(entry), data)


def zip_bomb(d: Path) -> None:
    """About 1 MB on disk, 1 GiB of zeros unpacked (declared honestly in the directory)."""
    good(d)
    body = json.dumps(_manifest()).encode()
    with zipfile.ZipFile(d / "in.zip", "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("manifest.json", body)
        zf.writestr("manifest.sha256", hashlib.sha256(body).hexdigest())
        with zf.open("weights.safetensors", "w", force_zip64=True) as fh:
            chunk = bytes(2**24)
            for _ in range(64):
                fh.write(chunk)


def lying_bomb(d: Path) -> None:
    """A member that declares 100 bytes but whose deflate data would unpack to far more."""
    import zlib

    good(d)
    big = zlib.compressobj(9, zlib.DEFLATED, -15)
    stream = big.compress(bytes(64 * 2**20)) + big.flush()
    body = json.dumps(_manifest()).encode()
    info = zipfile.ZipInfo("weights.safetensors")
    info.compress_type = zipfile.ZIP_DEFLATED
    with zipfile.ZipFile(d / "in.zip", "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("manifest.json", body)
        zf.writestr("manifest.sha256", hashlib.sha256(body).hexdigest())
        zf.writestr(info, b"x" * 100)
    raw = bytearray((d / "in.zip").read_bytes())
    # swap the 100-byte entry's compressed data for the bomb's stream, keeping the sizes it
    # declares: zipfile stops at the declared size and the CRC check fails
    small = zlib.compressobj(9, zlib.DEFLATED, -15)
    small_stream = small.compress(b"x" * 100) + small.flush()
    at = raw.find(small_stream)
    assert at > 0
    raw[at : at + len(small_stream)] = stream[: len(small_stream)]
    (d / "in.zip").write_bytes(bytes(raw))


def many_entries(d: Path) -> None:
    good(d)
    with zipfile.ZipFile(d / "in.zip", "w") as zf:
        for i in range(20_000):
            zf.writestr(f"e{i}", b"")


def duplicate_manifest(d: Path) -> None:
    import warnings

    good(d)
    first = json.dumps(_manifest(description="first")).encode()
    second = json.dumps(_manifest(description="second")).encode()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with zipfile.ZipFile(d / "in.zip", "w") as zf:
            zf.writestr("manifest.json", first)
            zf.writestr("manifest.sha256", hashlib.sha256(second).hexdigest())
            zf.writestr("manifest.json", second)


def truncated_export(d: Path) -> None:
    good(d)
    from optlib.library import OptionLibrary

    with OptionLibrary.open(d / "lib.db", readonly=True) as lib:
        lib.export("wood2", d / "in.zip")
    data = (d / "in.zip").read_bytes()
    (d / "in.zip").write_bytes(data[: len(data) // 2])


def exported(d: Path) -> None:
    good(d)
    from optlib.library import OptionLibrary

    with OptionLibrary.open(d / "lib.db", readonly=True) as lib:
        lib.export("wood2", d / "in.zip")


def encrypted_entry(d: Path) -> None:
    exported(d)
    raw = bytearray((d / "in.zip").read_bytes())
    # set the "encrypted" flag bit of every local and central header
    for sig, off in ((b"PK\x03\x04", 6), (b"PK\x01\x02", 8)):
        i = raw.find(sig)
        while i >= 0:
            raw[i + off] |= 1
            i = raw.find(sig, i + 4)
    (d / "in.zip").write_bytes(bytes(raw))


def fifo_file(name: str) -> Callable[[Path], None]:
    def setup(d: Path) -> None:
        good(d)
        os.mkfifo(d / name)

    return setup


def char_device(name: str) -> Callable[[Path], None]:
    """A character device node in the case folder (a copy of /dev/null's), root only."""

    def setup(d: Path) -> None:
        good(d)
        os.mknod(d / name, 0o666 | stat.S_IFCHR, os.makedev(1, 3))

    return setup


def symlink_to(name: str, target: str) -> Callable[[Path], None]:
    def setup(d: Path) -> None:
        good(d)
        (d / target).write_bytes(b"someone's file")
        os.symlink(d / target, d / name)

    return setup


def existing(name: str) -> Callable[[Path], None]:
    def setup(d: Path) -> None:
        good(d)
        (d / name).write_bytes(b"someone's file")

    return setup


# -- devices ------------------------------------------------------------------------------------
# ``{full}``, ``{null}``, ``{zero}`` in a case's argv are /dev/full, /dev/null, /dev/zero. Run as
# root, a regression could replace the real ones (an export renamed over /dev/full did, once),
# so as root they are device nodes of the same devices made in the case's own folder; anyone
# else cannot replace /dev's, so the real paths are used.
_DEVICES = {"full": (1, 7), "null": (1, 3), "zero": (1, 5)}


def _device(d: Path, name: str) -> Path:
    return d / f"dev-{name}" if os.geteuid() == 0 else Path(f"/dev/{name}")


def _make_devices(d: Path, argv: list[str]) -> bool:
    """Make the device nodes the argv names (as root); False if this system does not allow."""
    for name, (major, minor) in _DEVICES.items():
        if os.geteuid() == 0 and any("{" + name + "}" in a for a in argv):
            try:
                os.mknod(_device(d, name), 0o666 | stat.S_IFCHR, os.makedev(major, minor))
            except OSError:
                return False
    return True


# -- checks -------------------------------------------------------------------------------------


def no_terminal_escapes(d: Path, out: str) -> str | None:
    bad = sorted({hex(ord(c)) for c in out if (ord(c) < 32 and c != "\n") or 0x7F <= ord(c) < 0xA0})
    if "\u202e" in out:
        bad.append("0x202e")
    return f"stdout holds control characters {bad}" if bad else None


def dev_full_intact(d: Path, out: str) -> str | None:
    path = _device(d, "full")
    return None if stat.S_ISCHR(os.stat(path).st_mode) else f"{path} was replaced"


def still_zero_bytes(d: Path, out: str) -> str | None:
    size = (d / "lib.db").stat().st_size
    return None if size == 0 else f"the empty file became a {size}-byte library"


def imported(name: str, description: str | None = None) -> Callable[[Path, str], str | None]:
    def check(d: Path, out: str) -> str | None:
        con = sqlite3.connect(f"file:{d / 'lib.db'}?mode=ro", uri=True)
        rows = con.execute("SELECT description FROM options WHERE name = ?", (name,)).fetchall()
        con.close()
        if not rows:
            return f"{name} was not imported"
        if description is not None and rows[-1][0] != description:
            return f"{name} has description {rows[-1][0]!r}"
        return None

    return check


# -- the classes --------------------------------------------------------------------------------

DB = ["--db", "{tmp}/lib.db"]
READS = [
    ["ls"],
    ["ls", "--all", "--json"],
    ["show", "get_wood"],
    ["show", "wood2", "--json"],
    ["lineage", "wood2"],
    ["export", "wood2", "{tmp}/out.zip"],
    ["query", "SELECT name, version FROM options"],
    ["ls", "--retired", "--json"],
    ["runs", "--json"],
]
WRITES = [
    ["alias", "get_wood", "stable"],
    ["import", "{tmp}/in.zip"],
    ["init"],
    ["migrate"],
    ["retire", "get_wood", "--reason", "a sweep"],
]
CHECK = [["check"]]
TRAIN = ["train", "--env", "craftworld", "--task", "plank", "--options", "get_wood"]
OTHERS = [  # the other commands that take --db (a missing or unusable file stops them at once)
    [*TRAIN, "--steps", "100", "--workers", "1"],
    ["index", "fit", "--env", "craftworld", "--tasks", "20", "--epochs", "1"],
    ["index", "show", "--env", "craftworld"],
    ["retrieve", "--env", "craftworld", "--task", "plank"],
    ["annex", "1"],
]


def _with_zip(setup: Callable[[Path], None]) -> Callable[[Path], None]:
    """The set-up, plus a good export file ``in.zip`` for the import commands."""

    def s(d: Path) -> None:
        setup(d)
        if not (d / "in.zip").exists():
            src = _template().parent / "in.zip"
            if not src.exists():
                from optlib.library import OptionLibrary

                with OptionLibrary.open(_template(), readonly=True) as lib:
                    lib.export("wood2", src)
            shutil.copy(src, d / "in.zip")

    return s


DAMAGE = [damaged(p, f) for p in (2, 5, 9, -1) for f in ("garbage", "zeros")]

CLASSES: dict[str, list[Case]] = {
    # A damaged library: every command is one line (no traceback); one that writes refuses
    # before writing; check reports the damage; a read may go on where the pages are sound.
    "damaged_file": [
        *[Case([*a, *DB], _with_zip(s), expect="either") for s in DAMAGE for a in READS],
        *[Case([*a, *DB], _with_zip(s)) for s in DAMAGE for a in WRITES],
        *[Case([*a, *DB], s) for s in DAMAGE for a in CHECK],
        Case(["check", *DB], edited_json),
        Case(["ls", *DB], edited_json),
        Case(["show", "get_wood", *DB], edited_json),
        Case(["check", *DB], nan_weights_in_file),
        Case(["export", "wood2", "{tmp}/x.zip", *DB], nan_weights_in_file),
    ],
    # Not an optlib library (or not yet one): only init may make one; nothing else writes.
    "foreign_or_empty_file": [
        *[
            Case([*a, *DB], _with_zip(s), check=still_zero_bytes if s is zero_bytes else None)
            for s in (zero_bytes, tableless, foreign, random_bytes, header_only, text_file, newer)
            for a in (*READS, *WRITES[:2], WRITES[3], *CHECK)
        ],
        *[Case(["init", *DB], s) for s in (foreign, random_bytes, header_only, text_file, newer)],
        # an older schema: named by the reads, migrated by the writes
        *[Case([*a, *DB], _with_zip(older)) for a in (*READS, *CHECK)],
        *[Case([*a, *DB], _with_zip(older), expect="ok") for a in WRITES],
    ],
    # Paths that are not a usable library file.
    "paths": [
        *[
            Case([*a, *DB], _with_zip(s) if a[0] == "import" else s)
            for s in (fifo, dir_db, loop, dangling)
            for a in (*READS, *WRITES, *CHECK)
        ],
        *[Case([*a, "--db", "{null}"]) for a in (*READS, *WRITES, *CHECK)],
        *[Case([*a, "--db", ""]) for a in (*READS, *WRITES[:1], *CHECK)],
        *[Case([*a, "--db", ":memory:"]) for a in (*READS, *WRITES, *CHECK)],
        *[Case([*a, "--db", "{tmp}/" + "n" * 300 + ".db"]) for a in (*READS, *WRITES, *CHECK)],
        Case(["init", "--db", "{tmp}/no/such/folder/lib.db"]),
        Case(["init", "--db", "{tmp}/lib.db/inside.db"], good),
        Case(["--db", "", "ls"]),
        Case(["--db", ":memory:", "alias", "get_wood", "x"]),
        Case(["ls"], env={"OPTLIB_DB": ":memory:"}),
        Case(["--db", "{tmp}/lib.db", "ls"], fifo),
        # a missing file: every command refuses it (only init creates), with the hint
        *[Case([*a, *DB]) for a in (*READS, *WRITES[:2], WRITES[3], *CHECK, *OTHERS)],
        Case(["ls"]),  # ./optlib.db missing
        Case(["--db", "{tmp}/missing.db", "show", "get_wood"]),
        Case(["ls"], env={"OPTLIB_DB": "{tmp}/missing.db"}),
        # --db pointing at a FIFO or a damaged file in the other commands
        *[Case([*a, *DB], fifo) for a in OTHERS],
        *[Case([*a, *DB], zero_bytes, check=still_zero_bytes) for a in OTHERS],
    ],
    # A library file this process may not write: writes refuse in one line, reads work.
    "read_only_file": [
        *[Case([*a, *DB], read_only, teardown=undo_read_only, expect="ok") for a in READS[:5]],
        Case(
            ["query", "SELECT count(*) FROM options", *DB],
            read_only,
            teardown=undo_read_only,
            expect="ok",
        ),
        Case(["check", *DB], read_only, teardown=undo_read_only, expect="ok"),
        *[
            Case([*a, *DB], read_only, teardown=undo_read_only)
            for a in (WRITES[0], ["init"], ["migrate"])
        ],
    ],
    # Import of hostile or careless export files: refused whole, nothing written.
    "hostile_import": [
        *[
            Case(["import", "{tmp}/in.zip", *DB], s)
            for s in (
                nan_export(float("nan")),
                nan_export(float("inf")),
                nan_export(float("-inf")),
                zip_bomb,
                lying_bomb,
                many_entries,
                duplicate_manifest,
                truncated_export,
                encrypted_entry,
                export_zip(_manifest(description="A" * (8 * 2**20))),
                export_zip(body=b"[" * 200_000 + b"]" * 200_000),
                export_zip(body=b'{"format": "optlib-option", "format_version": 1, "option": '),
                export_zip(_manifest(version=10**30)),
                export_zip(_manifest(version=-1)),
                export_zip(_manifest(version="1")),
                export_zip(_manifest(name=5)),
                export_zip(_manifest(name="bad name!")),
                export_zip(_manifest(env=["x"])),
                export_zip(_manifest(kind="magic")),
                export_zip(_manifest(tags="not-a-list")),
                export_zip(_manifest(description=7)),
                export_zip(_manifest(metadata=[1, 2])),
                export_zip({**_manifest(), "lineage": {"parents": "get_wood", "seed": 10**40}}),
                export_zip({**_manifest(), "lineage": {"steps": -5}}),
                export_zip({**_manifest(), "format_version": 99}),
                export_zip({**_manifest(), "format": "zip"}),
                export_zip(_manifest({"sha256": 3}), b"xx"),
                export_zip(_manifest({"sha256": "ab", "tensors": [1, 2]}), b"xx"),
                export_zip(_manifest({"sha256": "ab", "tensors": {"w": {"dtype": "obj"}}}), b"x"),
                export_zip(_manifest(), b"weights without a manifest entry"),
                export_zip(_manifest(), checksum="0" * 64),
                export_zip(_manifest(), extra=(("../../evil.sh", b"rm -rf /"),)),
                fifo_file("in.zip"),
                char_device("in.zip") if os.geteuid() == 0 else fifo_file("in.zip"),
                both(good, lambda d: (d / "in.zip").mkdir()),
                both(good, lambda d: (d / "in.zip").write_bytes(os.urandom(5000))),
                both(good, lambda d: (d / "in.zip").write_bytes(b"")),
                good,  # in.zip missing
            )
        ],
        Case(["import", "{zero}", *DB], good),
        Case(["import", "{tmp}/" + "z" * 300 + ".zip", *DB], good),
    ],
    # Export never replaces anything but a regular file, and never half-writes one.
    "export_targets": [
        Case(["export", "wood2", "{full}", "--force", *DB], good, check=dev_full_intact),
        Case(["export", "wood2", "{full}", *DB], good, check=dev_full_intact),
        Case(["export", "wood2", "{null}", "--force", *DB], good),
        *(
            [Case(["export", "wood2", "{tmp}/dev", "--force", *DB], char_device("dev"))]
            if os.geteuid() == 0
            else []
        ),
        Case(["export", "wood2", "{tmp}/p", "--force", *DB], fifo_file("p")),
        Case(["export", "wood2", "{tmp}", "--force", *DB], good),
        Case(["export", "wood2", "{tmp}/link.zip", "--force", *DB], symlink_to("link.zip", "t")),
        Case(["export", "wood2", "{tmp}/kept.zip", *DB], existing("kept.zip")),
        Case(["export", "wood2", "{tmp}/no/dir/x.zip", *DB], good),
        Case(["export", "wood2", "{tmp}/" + "x" * 300 + ".zip", *DB], good),
        Case(["export", "wood2", "{tmp}/lib.db/x.zip", *DB], good),
        Case(["export", "wood2", "", *DB], good),
        Case(["export", "nosuch", "{tmp}/x.zip", *DB], good),
        Case(["export", "wood2", "{tmp}/loop/x.zip", *DB], both(good, loop_dir)),
    ],
    # Terminal escapes in stored text never reach the terminal raw (tables and plain output).
    "terminal_escapes": [
        Case(["show", "evil", *DB], good, expect="ok", check=no_terminal_escapes),
        Case(["ls", *DB], good, expect="ok", check=no_terminal_escapes),
        Case(["ls", "--all", *DB], good, expect="ok", check=no_terminal_escapes),
        Case(["ls", "--tag", "t\x1b[2J", *DB], good, expect="ok", check=no_terminal_escapes),
        Case(["lineage", "evil", *DB], good, expect="ok", check=no_terminal_escapes),
        *[
            Case([*a, *DB], retired_evil, expect="ok", check=no_terminal_escapes)
            for a in (["ls", "--retired"], ["ls", "--all"], ["show", "evil"], ["lineage", "evil"])
        ],
        Case(
            ["query", "SELECT description, tags FROM options", *DB],
            good,
            expect="ok",
            check=no_terminal_escapes,
        ),
        Case(["show", "evil", "--json", *DB], good, expect="ok", check=no_terminal_escapes),
        Case(
            ["import", "{tmp}/in.zip", *DB],
            export_zip(_manifest(description="\x1b]52;c;cGF3bmVk\x07\x9b2J")),
            expect="ok",
            check=imported("imp", "\x1b]52;c;cGF3bmVk\x07\x9b2J"),
        ),
        Case(["show", "\x1b[31mred", *DB], good, check=no_terminal_escapes),
        Case(["alias", "get_wood", "\x1b[2J", *DB], good),
        Case(["retire", "\x1b[31mred", *DB], good, check=no_terminal_escapes),
        Case(["retire", "get_wood", "--reason", "\x1b]52;c;cGF3bmVk\x07\udc80", *DB], good),
        Case(["export", "wood2", "{tmp}/\x1b[2J.zip", *DB], good, expect="ok"),
    ],
    # Numbers beyond int64, versions not in ASCII digits, limits out of range.
    "numbers": [
        *[
            Case([cmd, ref, *DB], good)
            for cmd in ("show", "lineage")
            for ref in (
                f"get_wood@{HUGE}",
                "get_wood@9223372036854775808",
                "get_wood@" + "9" * 5000,
                "get_wood@0",
                "get_wood@-1",
                "get_wood@\u0661",  # Arabic-Indic one
                "get_wood@\u00b2",  # superscript two
                "get_wood@\uff11",  # fullwidth one
                "get_wood@1\u0661",
                "get_wood@9223372036854775807",  # in range: not found
            )
        ],
        Case(["alias", f"get_wood@{HUGE}", "x", *DB], good),
        Case(["alias", "get_wood@\u0661", "x", *DB], good),
        Case(["retire", f"get_wood@{HUGE}", *DB], good),
        Case(["retire", "get_wood@\u0661", "--undo", *DB], good),
        Case(["export", f"get_wood@{HUGE}", "{tmp}/x.zip", *DB], good),
        Case(["annex", HUGE, *DB], good),
        Case(["annex", "-" + HUGE, *DB], good),
        *[
            Case(["query", "SELECT 1", *opt, *DB], good)
            for opt in (
                ["--max-rows", HUGE],
                ["--max-rows", "0"],
                ["--max-rows", "-1"],
                ["--max-rows", "1e3"],
                ["--timeout", "nan"],
                ["--timeout", "inf"],
                ["--timeout", "0"],
                ["--timeout", "-1"],
                ["--timeout", "1e300"],
                ["--timeout", "ten"],
            )
        ],
        *[
            Case(["bench", "library", *opt])
            for opt in (
                ["--options", HUGE],
                ["--options", "0"],
                ["--dim", HUGE],
                ["--batch", "-1"],
                ["--seed", HUGE],
                ["--seed", "-1"],
            )
        ],
    ],
    # `optlib query`: still read-only, and bounded in time and rows.
    "query_limits": [
        Case(
            [
                "query",
                "WITH RECURSIVE c(x) AS (SELECT 1 UNION ALL SELECT x + 1 FROM c) "
                "SELECT count(*) FROM c",
                "--timeout",
                "0.5",
                *DB,
            ],
            good,
        ),
        Case(
            [
                "query",
                "WITH RECURSIVE c(x) AS (SELECT 1 UNION ALL SELECT x + 1 FROM c LIMIT 10000000) "
                "SELECT x FROM c",
                *DB,
            ],
            good,
        ),
        Case(
            [
                "query",
                "WITH RECURSIVE c(x) AS (SELECT 1 UNION ALL SELECT x + 1 FROM c LIMIT 100) "
                "SELECT x FROM c",
                "--max-rows",
                "99",
                *DB,
            ],
            good,
        ),
        Case(["query", "SELECT randomblob(1000000000)", *DB], good),
        Case(["query", "SELECT 1", "--timeout", "0.5", *DB], good, expect="ok"),
        Case(
            [
                "query",
                "WITH RECURSIVE c(x) AS (SELECT 1 UNION ALL SELECT x + 1 FROM c LIMIT 100) "
                "SELECT x FROM c",
                "--max-rows",
                "100",
                *DB,
            ],
            good,
            expect="ok",
        ),
        *[
            Case(["query", sql, *DB], good)
            for sql in (
                "DELETE FROM options",
                "UPDATE aliases SET alias = 'x'",
                "DROP TABLE options",
                "INSERT INTO tasks (env, name, created_at) VALUES ('e', 't', 'now')",
                "ATTACH DATABASE '{tmp}/other.db' AS o",
                "PRAGMA query_only = 0",
                "PRAGMA journal_mode = DELETE",
                "VACUUM INTO '{tmp}/copy.db'",
                "CREATE TEMP TABLE t (x)",
                "SELECT 1; DELETE FROM options",
                "SELEC 1",
                "",
                "SELECT load_extension('/tmp/evil.so')",
            )
        ],
    ],
    # Unknown env families.
    "unknown_env": [
        Case(["ls", "--env", "nope", *DB], good),
        Case(["ls", "--env", "", *DB], good),
        Case(["ls", "--env", "craftworld2", *DB], good),
        Case(["ls", "--env", "\x1b[31m", *DB], good),
        Case(["index", "fit", "--env", "nope", *DB], good),
        Case(["index", "show", "--env", "nope", *DB], good),
        Case(["retrieve", "--env", "nope", "--task", "plank", *DB], good),
        Case([*TRAIN[:2], "nope", *TRAIN[3:], "--steps", "100", *DB], good),
    ],
    # Click usage errors: one line, exit 2 (not click's four-line usage text).
    "usage_errors": [
        *[
            Case([*a, "--no-such-flag", *DB], good)
            for a in (*READS, *WRITES, *CHECK, ["bench", "library"])
        ],
        Case(["show", *DB], good),
        Case(["alias", "get_wood", *DB], good),
        Case(["retire", *DB], good),
        Case(["retire", "get_wood", "--reason", *DB], good),
        Case(["export", "wood2", *DB], good),
        Case(["import", *DB], good),
        Case(["query", *DB], good),
        Case(["show", "a", "b", *DB], good),
        Case(["ls", "--db"], good),
        Case(["nosuchcommand"]),
        Case(["ls", "--kind", "magic", *DB], good),
        Case(["query", "SELECT 1", "--max-rows", "many", *DB], good),
    ],
    # Controls: good input still works (and writes where it should).
    "controls": [
        Case(["init", "--db", "{tmp}/new.db"], expect="ok"),
        Case(["init", *DB], zero_bytes, expect="ok"),
        Case(["init", *DB], good, expect="ok"),
        Case(["migrate", *DB], good, expect="ok"),
        *[Case([*a, *DB], good, expect="ok") for a in READS],
        Case(["ls", "--env", "CraftWorld", *DB], good, expect="ok"),
        Case(["alias", "get_wood", "stable", *DB], good, expect="ok"),
        Case(["retire", "get_wood", "--reason", "\x1b[2J", *DB], good, expect="ok"),
        Case(["import", "{tmp}/in.zip", *DB], exported, expect="ok", check=imported("wood2")),
        Case(
            ["export", "wood2", "{tmp}/kept.zip", "--force", *DB],
            existing("kept.zip"),
            expect="ok",
        ),
        Case(["check", *DB], good, expect="ok"),
        Case(["ls"], good, env={"OPTLIB_DB": "{tmp}/lib.db"}, expect="ok"),
        Case(["ls"], good, env={"OPTLIB_DB": ""}, expect="ok"),  # empty: unset, ./optlib.db
    ],
}


# `ls` with OPTLIB_DB="" reads ./optlib.db: the control's set-up puts the library there too.
CLASSES["controls"][-1].setup = both(good, lambda d: shutil.copy(d / "lib.db", d / "optlib.db"))


# -- running ------------------------------------------------------------------------------------


def _snapshot(d: Path) -> dict[str, str]:
    """Every name under ``d`` and the sha256 of each regular file (never opening a FIFO or a
    device; SQLite's own -wal/-shm side files come and go and are left out)."""
    out: dict[str, str] = {}
    for root, dirs, files in os.walk(d, followlinks=False):
        for name in dirs + files:
            p = Path(root) / name
            rel = str(p.relative_to(d))
            st = os.lstat(p)
            if stat.S_ISREG(st.st_mode):
                if not name.endswith(("-wal", "-shm")):
                    out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
            else:
                out[rel] = "dir" if stat.S_ISDIR(st.st_mode) else "other"
    return out


def _error_lines(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.strip()]


def run_case(case: Case, root: Path, seconds: float = CASE_SECONDS) -> tuple[str, str]:
    """Run one case in this process; return (outcome, detail). Outcomes: clean, ok, accepted,
    other, wrote, traceback, hang, failed (an expected exit 0 that did not come)."""
    d = Path(tempfile.mkdtemp(dir=root))
    d.chmod(0o755)
    try:
        try:
            if case.setup is not None:
                case.setup(d)
        except Exception:
            return "other", f"{case.argv}: the set-up failed:\n{traceback.format_exc()[-2000:]}"
        return _run_in(case, d, seconds)
    finally:
        if case.teardown is not None:
            case.teardown(d)


def _run_in(case: Case, d: Path, seconds: float) -> tuple[str, str]:
    from optlib.cli.main import main

    if not _make_devices(d, case.argv):
        return "skipped", f"{case.argv}: cannot make device nodes here"
    before = _snapshot(d)
    argv = [a.replace("{tmp}", str(d)) for a in case.argv]
    for name in _DEVICES:
        argv = [a.replace("{" + name + "}", str(_device(d, name))) for a in argv]
    saved_env = dict(os.environ)
    os.environ.pop("OPTLIB_DB", None)
    os.environ.update(
        {
            "OPTLIB_QUIET": "1",
            "CI": "1",
            **{k: v.replace("{tmp}", str(d)) for k, v in case.env.items()},
        }
    )
    cwd = os.getcwd()
    os.chdir(d)
    out, err = io.StringIO(), io.StringIO()

    def alarm(signum: int, frame: object) -> None:
        raise Hang

    seconds *= sweep.load_stretch()  # a deadline for hangs, not a timing
    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    t0 = time.monotonic()
    shown = [a[:60] + "..." if len(a) > 60 else a for a in case.argv]
    try:
        with redirect_stdout(out), redirect_stderr(err):
            rc = main(argv)
    except Hang:
        return "hang", f"{shown}: still running after {seconds:.0f} s"
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else 1
    except Exception:
        return "traceback", f"{shown}:\n{traceback.format_exc()[-3000:]}"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        os.chdir(cwd)
        os.environ.clear()
        os.environ.update(saved_env)
    took = time.monotonic() - t0
    text, stdout = err.getvalue(), out.getvalue()
    detail = f"{shown}: exit {rc} after {took:.1f} s; stderr: {text.strip()[-600:]!r}"
    extra = case.check(d, stdout) if case.check is not None else None
    if "Traceback" in text:
        return "traceback", detail
    if case.expect in ("ok", "either") and rc == 0:
        return ("wrote", f"{detail}; {extra}") if extra else ("ok", detail)
    if case.expect == "ok":
        return "failed", detail
    if rc == 0:
        return "accepted", detail
    lines = _error_lines(text)
    if rc != 2 or len(lines) != 1 or not lines[0].startswith("optlib: error: "):
        return "other", detail
    after = _snapshot(d)
    if after != before:
        changed = sorted(set(before.items()) ^ set(after.items()))
        return "wrote", f"{detail}; changed {changed[:4]}"
    if extra:
        return "wrote", f"{detail}; {extra}"
    return "clean", detail


def sweep_class(name: str) -> Counts:
    """Run one class in a child process (this file as a script), under a timeout."""
    cases = CLASSES[name]
    return sweep.sweep_class(__file__, name, len(cases), 120 + len(cases) * 5 + 2 * CASE_SECONDS)


def _child(name: str) -> None:
    root = Path(tempfile.mkdtemp(prefix=f"sweep-lib-{name}-"))
    try:
        for case in CLASSES[name]:
            outcome, detail = run_case(case, root)
            print("CASE " + json.dumps([outcome, detail]), flush=True)
    finally:
        shutil.rmtree(root, ignore_errors=True)
        if "lib" in _TEMPLATE:
            shutil.rmtree(_TEMPLATE["lib"].parent, ignore_errors=True)


def run_sweep(classes: list[str] | None = None) -> dict[str, Counts]:
    """Counts per class and ``"total"`` (the controls are counted apart)."""
    return sweep.run_sweep(classes or list(CLASSES), sweep_class)


# -- the tests: one per class -------------------------------------------------------------------

REFUSALS = [
    "damaged_file",
    "foreign_or_empty_file",
    "paths",
    "hostile_import",
    "export_targets",
    "terminal_escapes",
    "numbers",
    "query_limits",
    "unknown_env",
    "usage_errors",
]


@pytest.mark.parametrize("name", REFUSALS)
def test_bad_input_is_refused_in_one_line(name):
    if name == "paths" and not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs here")
    c = sweep_class(name)
    print(c.summary(name))
    assert c.tracebacks == c.hangs == c.accepted == c.other == c.wrote == 0, "\n\n".join(c.failures)
    assert c.clean_exit_2 + c.ok + c.skipped == c.tried, "\n\n".join(c.failures)


@pytest.mark.skipif(not _chattr_works(), reason="cannot make a file read-only here")
def test_read_only_library_reads_and_refuses_writes():
    c = sweep_class("read_only_file")
    print(c.summary("read_only_file"))
    assert c.tracebacks == c.hangs == c.accepted == c.other == c.wrote == 0, "\n\n".join(c.failures)
    assert c.ok == 7 and c.clean_exit_2 == 3


def test_controls_still_pass():
    c = sweep_class("controls")
    print(c.summary("controls"))
    assert c.ok == c.tried, "\n\n".join(c.failures)


def test_console_script_fifo_and_dev_full(tmp_path):
    """The installed ``optlib`` script itself: a FIFO as --db does not hang, /dev/full (as
    root: a node of the same device in tmp_path) is not replaced, a usage error is one line."""
    exe = shutil.which("optlib", path=str(Path(sys.executable).parent)) or shutil.which("optlib")
    cmd = [exe] if exe else [sys.executable, "-m", "optlib.cli.main"]
    if not _make_devices(tmp_path, ["{full}"]):
        pytest.skip("cannot make a device node here")
    full = str(_device(tmp_path, "full"))
    os.mkfifo(tmp_path / "f.db")
    db = tmp_path / "lib.db"
    subprocess.run([*cmd, "init", "--db", str(db)], check=True, capture_output=True)
    for args in (
        ["ls", "--db", str(tmp_path / "f.db")],
        ["export", "get_wood", full, "--force", "--db", str(db)],
        ["ls", "--no-such-flag", "--db", str(db)],
    ):
        p = subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=60)
        assert p.returncode == 2, (args, p.stderr)
        assert len(p.stderr.strip().splitlines()) == 1, p.stderr
        assert p.stderr.startswith("optlib: error: "), p.stderr
    assert stat.S_ISCHR(os.stat(full).st_mode)


if __name__ == "__main__":
    if len(sys.argv) == 2 and sys.argv[1] in CLASSES:
        _child(sys.argv[1])
    else:
        results = run_sweep()
        for cname, counts in results.items():
            print(counts.summary(cname))
            for line in counts.failures[:5]:
                print("   ", line.replace("\n", "\n    ")[:800])
