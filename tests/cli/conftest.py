"""Shared by the CLI tests: the library tests' filled library (as a fixture here too) and one
command run through the real entry point."""

from __future__ import annotations

from optlib.cli.main import main

from ..library.conftest import filled, snapshot

__all__ = ["filled", "run", "snapshot"]


def run(capsys, *args: str) -> tuple[int, str, str]:
    """``optlib ARGS`` in this process: its exit status, stdout and stderr."""
    rc = main(list(args))
    out, err = capsys.readouterr()
    return rc, out, err
