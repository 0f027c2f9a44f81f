"""docs/cli.md is the commands' own help: regenerate with `python -m optlib.cli._reference`."""

from pathlib import Path

from optlib.cli._reference import render_reference

DOC = Path(__file__).resolve().parents[2] / "docs" / "cli.md"


def test_cli_reference_is_current():
    assert DOC.read_text() == render_reference(), (
        "docs/cli.md is stale: run `python -m optlib.cli._reference > docs/cli.md`"
    )


def test_every_command_has_help():
    text = render_reference()
    for line in text.splitlines():
        if line.startswith("#") and "`optlib" in line:
            assert line.count("`") == 2
