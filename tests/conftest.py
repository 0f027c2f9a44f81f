"""Shared fixtures: every test gets its own library file and quiet progress bars."""

from __future__ import annotations

import os

import pytest

import optlib  # noqa: F401 - first: it pins the numeric libraries' kernels (core.isa)

os.environ.setdefault("OPTLIB_QUIET", "1")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The long tests first, longest first: xdist hands tests out in this order (one at a time:
    ``make test`` passes ``--maxschedchunk 1``), so a two-minute test collected last would run
    alone on one core at the end while the other waits."""

    def seconds(item: pytest.Item) -> float:
        mark = item.get_closest_marker("slow")
        return 0.0 if mark is None else float(mark.kwargs.get("seconds", 1.0))

    items.sort(key=seconds, reverse=True)  # stable: the rest keep their order


@pytest.fixture
def db_file(tmp_path):
    """Path of a fresh (not yet created) library file."""
    return tmp_path / "lib.db"
