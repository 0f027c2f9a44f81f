"""One thread per process for the small matrix products of the loop (numpy's OpenBLAS, torch).

The loop's products are small (a neural option's 8 symmetric views of one observation through a
64-wide network, an index fit's batches of 32), and optlib runs its parallel work as processes
(one seed each). A multi-threaded BLAS on such products costs more than it gives, and on a
shared 2-core machine its threads wait on each other: the same forward pass of a neural option
took 2.5 ms on one OpenBLAS thread and 12-100 ms on two under other work's load. The thread
count also changes the float rounding of products with a long inner dimension, so a fixed count
keeps a seed's result the same on machines with another number of cores.
"""

from __future__ import annotations

import ctypes
import functools
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@functools.cache
def _openblas() -> list[tuple[object, object]]:
    """(get, set) thread-count functions of each OpenBLAS loaded in this process (Linux; empty
    elsewhere, or when none is loaded). Looked up once (reading the maps costs ~2 ms)."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return []
    paths = sorted(
        {
            line.split(None, 5)[-1]
            for line in maps.splitlines()
            if "openblas" in line.rsplit("/", 1)[-1].lower() and ".so" in line
        }
    )
    found = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in (
            "scipy_openblas_{}_num_threads64_",
            "openblas_{}_num_threads64_",
            "openblas_{}_num_threads",
        ):
            get, set_ = name.format("get"), name.format("set")
            if hasattr(lib, get) and hasattr(lib, set_):
                found.append((getattr(lib, get), getattr(lib, set_)))
                break
    return found


@contextmanager
def single_threaded() -> Iterator[None]:
    """Run the block with one OpenBLAS thread (numpy) and one torch thread; restores both."""
    import numpy  # noqa: F401 - numpy's OpenBLAS must be loaded to be found
    import torch

    blas = _openblas()
    before = [int(get()) for get, _ in blas]
    torch_before = torch.get_num_threads()
    for _, set_ in blas:
        set_(1)
    torch.set_num_threads(1)
    try:
        yield
    finally:
        for (_, set_), n in zip(blas, before, strict=True):
            set_(n)
        torch.set_num_threads(torch_before)
