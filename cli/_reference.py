"""Render the CLI reference (docs/cli.md) from the click commands themselves.

``python -m optlib.cli._reference > docs/cli.md`` regenerates it; tests/cli/test_reference.py
fails when the page and the commands disagree. Run as a script it lists the built-in env
families only (``OPTLIB_PLUGINS=0``): the page is a fresh clone's, whatever plugins this
environment has installed.
"""

from __future__ import annotations

import os

import click

HEADER = """# CLI reference

Generated from the commands' own help by `python -m optlib.cli._reference > docs/cli.md`
(a test keeps this page equal to the generated text).

Every command that reads or writes a library takes `--db PATH` (default: `$OPTLIB_DB`, else
`./optlib.db`). Only `optlib init` (and `optlib demo`, which runs it first) creates a library file;
every other command refuses a missing one, and the commands that only read it never write to it. `--json` prints
machine-readable JSON and nothing else on stdout. Bad input, a usage error included (an unknown
option, a value out of range), prints one line `optlib: error: ...` on stderr and exits with
status 2; nothing is written.
"""


def _walk(cmd: click.Command, path: list[str]):
    yield path, cmd
    if isinstance(cmd, click.Group):
        for name in sorted(cmd.commands):
            yield from _walk(cmd.commands[name], [*path, name])


def render_reference() -> str:
    from optlib.cli.main import cli

    parts = [HEADER]
    for path, cmd in _walk(cli, ["optlib"]):
        name = " ".join(path)
        with click.Context(
            cmd,
            info_name=name,
            terminal_width=100,
            max_content_width=100,
            help_option_names=["-h", "--help"],
        ) as ctx:
            text = cmd.get_help(ctx)
        level = "#" * min(len(path) + 1, 4)
        parts.append(f"{level} `{name}`\n\n```text\n{text}\n```\n")
    return "\n".join(parts)


if __name__ == "__main__":
    os.environ["OPTLIB_PLUGINS"] = "0"  # before the commands' help lists the families
    print(render_reference(), end="")
