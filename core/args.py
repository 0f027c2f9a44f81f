"""The Python API's argument checks: what click checks for the CLI, for callers of ``optlib.*``.

Why: the CLI's options carry their types and ranges (``core.limits``), but a Python caller
passes anything, and a count of ``10**9``, a seed of ``-1`` or a ``'no'`` taken as true would
hang, fail deep inside with a bare ``TypeError``, or do the opposite of what was meant. Each
check returns the value as the plain Python type (a numpy integer becomes an ``int``, so the
records stay JSON) or raises :class:`~optlib.core.errors.InvalidInputError` naming the argument.
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Sequence
from typing import Any

from optlib.core.errors import InvalidInputError
from optlib.core.limits import MAX_SEED


def count(name: str, value: Any, lo: int, hi: int) -> int:
    """An integer in ``[lo, hi]`` (a bool or a float is refused, not rounded)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise InvalidInputError(f"{name} must be an integer, got {value!r}")
    if not lo <= int(value) <= hi:
        raise InvalidInputError(f"{name} must be in [{lo}, {hi}], got {int(value)}")
    return int(value)


def optional_count(name: str, value: Any, lo: int, hi: int) -> int | None:
    return None if value is None else count(name, value, lo, hi)


def seed(name: str, value: Any) -> int:
    """A seed: an integer in ``[0, MAX_SEED]``."""
    return count(name, value, 0, MAX_SEED)


def flag(name: str, value: Any) -> bool:
    """A bool (``'no'`` is a string, not false)."""
    if not isinstance(value, bool):
        raise InvalidInputError(f"{name} must be True or False, got {value!r}")
    return value


def fraction(name: str, value: Any) -> float | None:
    """None or a finite real number (the ranges are the selection rule's own)."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise InvalidInputError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def text(name: str, value: Any) -> str:
    if not isinstance(value, str):
        raise InvalidInputError(f"{name} must be a string, got {value!r}")
    return value


def env(name: str, value: Any) -> str:
    """An env family's name as commands read it (``core.names.fold``: "CraftWorld" is
    "craftworld"), so that what comes back names the family as the CLI does."""
    from optlib.core.names import fold

    return fold(text(name, value))


def names(name: str, value: Any) -> list[str]:
    """Option names or refs: a comma list in one string, or a sequence of strings."""
    if isinstance(value, str):
        out = [s.strip() for s in value.split(",") if s.strip()]
        if not out and value.strip():  # "," names nothing: a slip rather than a choice
            raise InvalidInputError(f"{name} {value!r} names no option")
        return out
    if not isinstance(value, Sequence) or not all(isinstance(v, str) for v in value):
        raise InvalidInputError(f"{name} must be option names (a list of strings), got {value!r}")
    return list(value)


def path(name: str, value: Any) -> str | None:
    """None or a path (a string or ``os.PathLike``)."""
    if value is None:
        return None
    if not isinstance(value, str | os.PathLike):
        raise InvalidInputError(f"{name} must be a path, got {value!r}")
    return os.fspath(value)
