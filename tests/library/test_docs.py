"""docs/library.md stays true: every table and column, every CLI command, every public method."""

from __future__ import annotations

import re
from pathlib import Path

from optlib.cli import library as cli_library
from optlib.cli import lineage as cli_lineage
from optlib.cli import retire as cli_retire
from optlib.cli import runs as cli_runs
from optlib.library import OptionLibrary

DOC = Path(__file__).resolve().parents[2] / "docs" / "library.md"


def _doc_tables(text: str) -> dict[str, set[str]]:
    """``### `table` `` sections -> the first-column names of the markdown table that follows."""
    out: dict[str, set[str]] = {}
    for section in re.split(r"^### ", text, flags=re.M)[1:]:
        m = re.match(r"`(\w+)`", section)
        if not m:
            continue
        cols = re.findall(r"^\| `(\w+)` \|", section, flags=re.M)
        out[m.group(1)] = set(cols)
    return out


def test_doc_lists_every_table_and_column(db_file):
    documented = _doc_tables(DOC.read_text())
    with OptionLibrary.open(db_file) as lib:
        tables = [
            r[0]
            for r in lib.conn.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%'"
            )
        ]
        for table in tables:
            cols = {r[1] for r in lib.conn.execute(f'PRAGMA table_info("{table}")')}
            assert table in documented, f"table {table} is not documented"
            assert documented[table] == cols, f"docs of {table} differ: {documented[table] ^ cols}"
    assert set(documented) == set(tables)


def test_doc_lists_every_command_and_method():
    text = DOC.read_text()
    for cmd in (
        cli_library.init_cmd,
        cli_library.migrate_cmd,
        cli_library.ls_cmd,
        cli_library.show_cmd,
        cli_lineage.lineage_cmd,
        cli_library.alias_cmd,
        cli_library.export_cmd,
        cli_library.import_cmd,
        cli_library.query_cmd,
        cli_library.check_cmd,
        cli_retire.retire_cmd,
        cli_runs.runs_cmd,
    ):
        assert f"`optlib {cmd.name}" in text, cmd.name
        for param in cmd.params:
            for opt in param.opts:
                if opt.startswith("--"):
                    assert opt in text, f"{cmd.name} {opt}"
    assert "`optlib bench library" in text
    # The facade and its mixins (options, weights, keys, runs, lineage), each name once.
    members = {n: v for k in reversed(OptionLibrary.__mro__[:-1]) for n, v in vars(k).items()}
    public = [
        n
        for n, v in members.items()
        if not n.startswith("_") and (callable(v) or isinstance(v, (property, classmethod)))
    ]
    assert {"add", "weights", "keys", "runs", "lineage", "export"} <= set(public)
    for name in public:
        if name in ("conn", "db"):
            continue
        assert re.search(rf"`{name}\(|`{name}`|, `?{name}\b|`OptionLibrary\.{name}\(", text), name
