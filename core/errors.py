"""The error types that the CLI turns into a one-line message and exit status 2."""

from __future__ import annotations


class OptlibError(Exception):
    """Bad input or a request that cannot be met; the CLI prints it on one line, exits 2.

    Raise it (or a subclass) before anything is written, so that nothing is half-done.
    """

    exit_code = 2


class NotFoundError(OptlibError):
    """A named thing (option, run, task, index, env) does not exist."""


class InvalidInputError(OptlibError):
    """A malformed argument, file or value."""


class IntegrityError(OptlibError):
    """Stored data fails verification (checksum, shape, NaN, tampered export)."""


class RunFailed(OptlibError):
    """Work that had started failed partway (e.g. one seed of a stream raised); what finished
    is kept, and the message says how to go on. Exit status 1: not bad input."""

    exit_code = 1
