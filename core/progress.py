"""Progress bars on a terminal, silence in CI and pipes."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

from tqdm import tqdm

T = TypeVar("T")


def progress_enabled() -> bool:
    """True when stderr is a terminal and we are not in CI (``CI`` unset) or asked to be quiet."""
    if os.environ.get("CI") or os.environ.get("OPTLIB_QUIET"):
        return False
    return sys.stderr.isatty()


def progress(
    iterable: Iterable[T] | None = None, *, total: int | None = None, desc: str = ""
) -> Iterator[T] | tqdm:
    """A tqdm bar on stderr that is disabled where nobody is watching."""
    return tqdm(
        iterable,
        total=total,
        desc=desc,
        disable=not progress_enabled(),
        file=sys.stderr,
        leave=False,
    )
