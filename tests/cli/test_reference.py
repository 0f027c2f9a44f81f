"""docs/cli.md is the commands' own help: regenerate with `python -m optlib.cli._reference`."""

import subprocess
import sys
from pathlib import Path

import click

from optlib.cli._reference import _walk
from optlib.cli.main import cli

DOC = Path(__file__).resolve().parents[2] / "docs" / "cli.md"


def _flat(text: str) -> str:
    return " ".join(text.split())


def _section(doc: str, name: str) -> str:
    """The ```text block under the heading of command ``name``."""
    head = f"`{name}`\n\n```text\n"
    assert head in doc, f"docs/cli.md has no section for `{name}`"
    start = doc.index(head) + len(head)
    return doc[start : doc.index("\n```\n", start)]


def test_cli_reference_is_current():
    # in a fresh process: the page lists the built-in families, whatever plugins this
    # environment has installed (before: `pip install ./examples/corridor` failed this test)
    out = subprocess.run(
        [sys.executable, "-m", "optlib.cli._reference"], capture_output=True, text=True, check=True
    ).stdout
    assert DOC.read_text() == out, (
        "docs/cli.md is stale: run `python -m optlib.cli._reference > docs/cli.md`"
    )


def test_every_command_has_help():
    """Each command (and group) has help text of its own, and docs/cli.md shows it, with every
    option of the command, in that command's section."""
    doc = DOC.read_text()
    seen = 0
    for path, cmd in _walk(cli, ["optlib"]):
        name = " ".join(path)
        text = (cmd.help or "").split("\f")[0].strip()
        assert text, f"`{name}` has no help text"
        section = _flat(_section(doc, name))
        first = text.split("\n\n")[0].replace("\b", "")
        assert _flat(first) in section, f"the help of `{name}` is not in its docs/cli.md section"
        for param in cmd.params:
            if isinstance(param, click.Option):
                for opt in param.opts:
                    assert opt in section, f"`{name}` {opt} is not in docs/cli.md"
        seen += 1
    assert seen > 20
