"""No package module above 500 lines without a reason (issue #15, "One home per thing").

Every ``.py`` file of the package folders (the top-level folders with an ``__init__.py``, their
subpackages included; not tests/ or experiments/) has at most :data:`LIMIT` lines, or its module
docstring says why it stays one module, in a paragraph that starts with :data:`REASON` (see
adaptation/trainer.py). A module that does more than one thing is split instead, each new
module named for the one thing it does.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LIMIT = 500
REASON = "Why one module above 500 lines:"
NOT_PACKAGES = {"tests", "experiments", "examples"}


def _package_modules() -> list[Path]:
    parts = sorted(
        p for p in ROOT.iterdir() if (p / "__init__.py").is_file() and p.name not in NOT_PACKAGES
    )
    return [f for part in parts for f in sorted(part.rglob("*.py"))]


def _has_reason(text: str, path: Path) -> bool:
    doc = ast.get_docstring(ast.parse(text, str(path))) or ""
    return any(par.strip().startswith(REASON) for par in doc.split("\n\n"))


def test_the_package_folders_are_walked():
    parts = {p.relative_to(ROOT).parts[0] for p in _package_modules()}
    assert {"core", "envs", "library", "retrieval", "adaptation", "annexation"} <= parts
    assert {"streams", "optlib", "cli"} <= parts
    assert not parts & NOT_PACKAGES
    assert any(p.parent.name == "kitchen" for p in _package_modules())  # subpackages too


def test_no_module_above_the_limit_without_a_reason():
    bad = []
    for path in _package_modules():
        text = path.read_text()
        lines = len(text.splitlines())
        if lines > LIMIT and not _has_reason(text, path):
            bad.append(f"{path.relative_to(ROOT)}: {lines} lines")
    assert not bad, (
        f"modules above {LIMIT} lines whose docstring gives no reason (a paragraph starting "
        f"{REASON!r}): split them, or say why they are one module:\n" + "\n".join(bad)
    )


def test_the_reason_check_reads_the_docstring_only():
    path = Path("m.py")
    assert _has_reason(f'"""Title.\n\n{REASON} one class."""\n', path)
    assert not _has_reason(f'"""Title."""\n\n# {REASON} a comment is not a docstring\n', path)
    assert not _has_reason('"""Title: no reason."""\n', path)
