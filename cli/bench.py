"""``optlib bench ...``: speed and memory figures as JSON. Each part adds its subcommand here
(``bench library``, ``bench env``, ``bench retrieval``, ``bench train``) from its own CLI module."""

from __future__ import annotations

import click


@click.group()
def bench() -> None:
    """Benchmarks (speed/memory figures; --json for machine-readable output)."""


def register(cli: click.Group) -> None:
    cli.add_command(bench)
