"""Checks at the edge of the training-side commands: bounded counts, finite fractions and
library / output paths, all refused before any work starts."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import click

from optlib.core.errors import InvalidInputError


def count(lo: int, hi: int) -> click.IntRange:
    """An integer option in ``[lo, hi]``; click prints the range in the help text."""
    return click.IntRange(lo, hi)


class FiniteFloatRange(click.FloatRange):
    """A float range that also refuses NaN (which passes every comparison) and infinities."""

    name = "float"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        rv = click.FLOAT.convert(value, param, ctx)
        if not math.isfinite(rv):
            self.fail(f"{value!r} is not a finite number.", param, ctx)
        return super().convert(rv, param, ctx)


def int_list(what: str, text: str, lo: int, hi: int) -> list[int]:
    """A comma list of distinct integers in ``[lo, hi]`` (``1,64,1024``); an empty item
    (``1,,2``), a repeat or anything else is refused with one line."""
    items = [t.strip() for t in text.split(",")]
    try:
        out = [int(t) for t in items]
    except ValueError:
        raise InvalidInputError(f"{what} takes a comma list of integers, got {text!r}") from None
    if not all(lo <= v <= hi for v in out):
        raise InvalidInputError(f"{what} values must be integers in [{lo}, {hi}], got {text!r}")
    if len(set(out)) != len(out):
        raise InvalidInputError(f"{what} {text!r} repeats a value")
    return out


TOP_P = FiniteFloatRange(0.0, 1.0, min_open=True)
"""A nucleus mass p in (0, 1]."""


def check_png(path: str | os.PathLike, what: str = "--out") -> Path:
    """A path to write a PNG at: refused unless it ends in ``.png`` (matplotlib would pick
    another format from the name, or fail with a traceback)."""
    p = Path(path)
    if p.suffix.lower() != ".png":
        raise InvalidInputError(f"{what} {path}: expected a .png path")
    return p


def check_out_dir(path: str | os.PathLike | None, what: str = "--out") -> None:
    """Refuse an output folder that exists as a file (the first log write would fail)."""
    if path is None:
        return
    if not str(path).strip():  # "" would write into the current folder's default paths
        raise InvalidInputError(f"{what} '' names no folder (leave it out for the default)")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InvalidInputError(f"{what} {p} is a file, not a folder")
    # The folder is made later: its nearest existing ancestor must be a writable folder.
    up = p.absolute()
    while not up.exists():
        up = up.parent
    if not up.is_dir():
        raise InvalidInputError(f"{what} {p}: {up} is a file, not a folder")
    if not os.access(up, os.W_OK | os.X_OK):
        raise InvalidInputError(f"{what} {p}: cannot write in {up}")
