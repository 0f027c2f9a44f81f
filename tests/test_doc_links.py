"""Every link into a heading of README.md and docs/ (``file.md#anchor``) names a heading that
exists, as GitHub spells its anchor: headings get renamed, and the links to them rot unseen."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"\]\(([^)#\s]*\.md)?#([^)\s]+)\)")


def anchors(page: Path) -> set[str]:
    """GitHub's anchors of ``page``'s headings: lower case, punctuation dropped, spaces to -."""
    out = set()
    for line in page.read_text().splitlines():
        m = re.match(r"^#+\s+(.*)", line)
        if m:
            out.add(re.sub(r"[^\w\- ]", "", m.group(1).strip().lower()).replace(" ", "-"))
    return out


def test_every_heading_link_resolves():
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    bad = []
    for page in pages:
        for m in LINK.finditer(page.read_text()):
            target = (page.parent / m.group(1)).resolve() if m.group(1) else page
            if not target.exists() or m.group(2) not in anchors(target):
                bad.append(f"{page.relative_to(ROOT)}: {m.group(0)}")
    assert not bad, bad
