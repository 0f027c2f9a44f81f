"""``optlib demo``: the main job, what ``make demo`` runs (``optlib init``, then the short
CraftWorld demo stream on the library)."""

from __future__ import annotations

import click

from optlib.cli._checks import check_out_dir
from optlib.cli._common import db_option, json_option, open_library
from optlib.cli.stream import echo_stream


@click.command("demo")
@db_option(create=True)
@click.option("--out", "out", default="runs/demo", show_default=True, help="Output folder.")
@json_option
def demo_cmd(db: str | None, out: str, as_json: bool) -> None:
    """The whole loop, learnt by RL: `optlib init` on the library (created if missing), then the
    shipped demo-stream on it - the retrieval index fitted, plank (without use_workshop0)
    learnt by the augmented agent and its base network annexed as make_plank, then hammer and
    bed retrieved through the index and learnt with it, each against its baseline without it.
    Prints the stream's table and writes its PNGs."""
    from optlib import register_builtins
    from optlib.envs.builtins import builtin_specs
    from optlib.streams import STREAMS_DIR, load_stream, run_stream

    stream = STREAMS_DIR / "demo-stream.toml"
    load_stream(stream)  # the shipped file is checked before the library is touched
    check_out_dir(out)
    specs = builtin_specs()
    with open_library(db, write=True, create=True) as lib:  # what `optlib init` does
        path, added = lib.path, register_builtins(lib, specs)
    if added and not as_json:
        click.echo(f"initialised {path}: added {added} pre-encoded options", err=True)
    doc = run_stream(stream, db=path, seeds=1, out=out, quiet=as_json)
    echo_stream(doc, as_json)


def register(cli: click.Group) -> None:
    cli.add_command(demo_cmd)
