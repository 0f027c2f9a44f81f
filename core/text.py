"""Text for a terminal: control characters escaped, rows as an aligned table.

Every layer prints tables (the CLI, a stream's report), so they live here, at the bottom.
"""

from __future__ import annotations

import unicodedata
from collections.abc import Sequence
from typing import Any

#: Unicode bidirectional controls: printable by ``str.isprintable`` but able to reorder a line.
_BIDI = frozenset("\u061c\u200e\u200f\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069")


def safe_text(value: Any) -> str:
    """``str(value)`` with every control character written as an escape (``\\x1b``, ``\\n``,
    ``\\u202e``), so that text from a library or an imported file cannot drive the terminal
    or break a table's lines. Printable text (any script) is unchanged."""
    s = str(value)
    if s.isprintable():
        return s
    out = []
    for ch in s:
        if ch in _BIDI or unicodedata.category(ch) in ("Cc", "Cs", "Zl", "Zp"):
            out.append(ch.encode("unicode_escape", "backslashreplace").decode("ascii"))
        else:
            out.append(ch)
    return "".join(out)


def format_table(rows: Sequence[dict[str, Any]], columns: Sequence[str] | None = None) -> str:
    """Rows as an aligned text table (numbers right-aligned, floats to 3 decimals); control
    characters in cells are escaped (:func:`safe_text`)."""
    if not rows:
        return "(no rows)"
    columns = list(columns or rows[0].keys())

    def cell(v: Any) -> str:
        if v is None:
            return ""
        if isinstance(v, float):
            return f"{v:.3f}"
        if isinstance(v, (list, tuple)):
            return safe_text(",".join(str(x) for x in v))
        return safe_text(v)

    cells = [[cell(r.get(c)) for c in columns] for r in rows]
    names = [safe_text(c) for c in columns]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(names)]
    numeric = [
        all(isinstance(r.get(c), (int, float)) or r.get(c) is None for r in rows) for c in columns
    ]
    lines = ["  ".join(c.ljust(w) for c, w in zip(names, widths, strict=True)).rstrip()]
    lines.append("  ".join("-" * w for w in widths))
    for row in cells:
        lines.append(
            "  ".join(
                (v.rjust(w) if num else v.ljust(w))
                for v, w, num in zip(row, widths, numeric, strict=True)
            ).rstrip()
        )
    return "\n".join(lines)
