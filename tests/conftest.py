"""Shared fixtures: every test gets its own library file and quiet progress bars."""

from __future__ import annotations

import os

import pytest

import optlib  # noqa: F401 - first: it pins the numeric libraries' kernels (core.isa)

os.environ.setdefault("OPTLIB_QUIET", "1")


@pytest.fixture
def db_file(tmp_path):
    """Path of a fresh (not yet created) library file."""
    return tmp_path / "lib.db"
