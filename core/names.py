"""The name rules every layer shares: an option or task name, an identifier (an env family, an
index, a kind). The store refuses a row that breaks them, and the env catalogue a plugin whose
names would be refused there later."""

from __future__ import annotations

import re

NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+:/\-]{0,127}")
"""An option or task name: a letter or digit, then letters, digits and ``_ . + : / -``."""

IDENT_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.:/\-]{0,127}")
"""An identifier (an env family, an index, a kind): as a name, without ``+``."""


def fold(name: str) -> str:
    """An env family's name as commands read it: any case, ``-`` and ``_`` ignored
    (``--env Craft_World`` is ``craftworld``)."""
    return name.lower().replace("-", "").replace("_", "")
