"""Read-only opens leave the folder as they found it: no -wal or -shm file behind ``optlib ls``
(SQLite keeps both after a read-only connection), while a reader or writer that still has the
file open keeps them and goes on working, and a read-only open never copies a writer's log
into the file."""

from __future__ import annotations

from pathlib import Path

from optlib.cli.main import main
from optlib.library import OptionLibrary


def _sidecars(path: Path) -> list[str]:
    return sorted(p.name for p in path.parent.iterdir() if p.name != path.name)


def test_a_read_only_open_leaves_no_sidecars(db_file, capsys):
    OptionLibrary.open(db_file).close()
    assert _sidecars(db_file) == []
    with OptionLibrary.open(db_file, readonly=True) as lib:
        assert lib.find() == [] and _sidecars(db_file)  # WAL: SQLite needs them while open
    assert _sidecars(db_file) == []
    assert main(["init", "--db", str(db_file)]) == 0
    assert main(["ls", "--db", str(db_file)]) == 0  # before: both files stayed
    assert main(["show", "get_wood", "--db", str(db_file)]) == 0
    capsys.readouterr()
    assert _sidecars(db_file) == []


def test_an_open_writer_or_reader_keeps_them_and_goes_on(db_file):
    OptionLibrary.open(db_file).close()
    writer = OptionLibrary.open(db_file)
    with OptionLibrary.open(db_file, readonly=True) as reader:
        assert reader.find() == []
    assert _sidecars(db_file) == [f"{db_file.name}-shm", f"{db_file.name}-wal"]
    writer.add("chop", env="craftworld", kind="scripted")
    first = OptionLibrary.open(db_file, readonly=True)
    with OptionLibrary.open(db_file, readonly=True) as second:
        assert [r.ref for r in second.find()] == ["chop@1"]
    writer.close()
    assert [r.ref for r in first.find()] == ["chop@1"]  # the other reader reads on
    first.close()
    # the log holds the writer's pages, which only a writer copies into the file: they stay
    # (as SQLite leaves them) until the next read-write open closes
    assert _sidecars(db_file)
    OptionLibrary.open(db_file).close()
    assert _sidecars(db_file) == []
    with OptionLibrary.open(db_file, readonly=True) as lib:
        assert [r.ref for r in lib.find()] == ["chop@1"]
