"""The layers import downward only (docs/architecture.md): every arrow is in the table, no cycles.

Each module's imports are parsed (``import optlib.x`` and ``from optlib.x import ...``, at any
depth of the module, function-level imports included), so a lazy import cannot hide an arrow.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: For each top-level part, the parts it may import (besides itself).
MAY_IMPORT: dict[str, set[str]] = {
    "core": set(),
    "envs": {"core"},
    "library": {"core"},
    "retrieval": {"core", "envs", "library"},
    "adaptation": {"core", "envs", "library"},
    "annexation": {"core", "envs", "library", "retrieval", "adaptation"},
    "streams": {"core", "envs", "library", "retrieval", "adaptation", "annexation"},
    "optlib": {"core", "envs", "library", "retrieval", "adaptation", "annexation", "streams"},
    "cli": {
        "core",
        "envs",
        "library",
        "retrieval",
        "adaptation",
        "annexation",
        "streams",
        "optlib",
    },
}


def _imports(path: Path) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
        elif isinstance(node, ast.ImportFrom) and node.level:
            raise AssertionError(f"{path}:{node.lineno}: relative import; write optlib.<part>")
    return out


def _arrows() -> list[tuple[str, str, str]]:
    """(where, from part, to part) for every optlib import between parts."""
    arrows = []
    for part in MAY_IMPORT:
        for path in sorted((ROOT / part).rglob("*.py")):
            for line, mod in _imports(path):
                bits = mod.split(".")
                if bits[0] == "optlib" and len(bits) > 1 and bits[1] != part:
                    arrows.append((f"{path.relative_to(ROOT)}:{line}", part, bits[1]))
    return arrows


def test_every_part_is_in_the_table():
    parts = {p.name for p in ROOT.iterdir() if (p / "__init__.py").is_file()}
    assert parts == set(MAY_IMPORT)


def test_imports_go_down_the_layers_only():
    bad = [f"{where}: {a} -> {b}" for where, a, b in _arrows() if b not in MAY_IMPORT[a]]
    assert not bad, "imports outside docs/architecture.md's table:\n" + "\n".join(bad)


def test_the_table_has_no_cycles():
    seen: dict[str, int] = {}

    def visit(part: str, stack: tuple[str, ...]) -> None:
        if part in stack:
            raise AssertionError(" -> ".join((*stack, part)))
        for dep in MAY_IMPORT[part]:
            visit(dep, (*stack, part))
        seen[part] = 1

    for part in MAY_IMPORT:
        visit(part, ())
    assert len(seen) == len(MAY_IMPORT)


@pytest.mark.parametrize("part", sorted(MAY_IMPORT))
def test_the_architecture_page_names_every_part(part):
    page = (ROOT / "docs" / "architecture.md").read_text()
    assert f"`{part}/`" in page
