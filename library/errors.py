"""Errors specific to the option store (all are :class:`OptlibError`, so the CLI exits 2)."""

from __future__ import annotations

from optlib.core.errors import InvalidInputError, OptlibError


class LibraryFileError(OptlibError):
    """The library file is missing, not SQLite, not an optlib library, or cannot be opened."""


class SchemaVersionError(LibraryFileError):
    """The file was written by a newer optlib (or needs a migration a read-only open can't run)."""


class ReadOnlyError(InvalidInputError):
    """A write was attempted through a library opened with ``readonly=True``."""
