"""``optlib lineage``: an option's ancestry as a tree, parents first.

Read-only (the library is opened with ``write=False``); ``--json`` prints the tree that
:meth:`optlib.library.OptionLibrary.lineage` returns.
"""

from __future__ import annotations

import sys

import click

from optlib.cli._common import db_option, emit_json, json_option, open_library, safe_text


def _lineage_lines(tree: dict) -> list[str]:
    """Parents first: a node's ancestors are printed above it, one indent deeper (a walk with
    its own stack, so thousands of generations print)."""
    lines: list[str] = []
    stack: list[tuple[dict, int, bool]] = [(tree, 0, False)]
    while stack:
        node, depth, parents_done = stack.pop()
        if not parents_done:
            stack.append((node, depth, True))
            stack.extend((p, depth + 1, False) for p in reversed(node["parents"]))
            continue
        lines.append(_lineage_line(node, depth))
    return lines


def _lineage_line(node: dict, depth: int) -> str:
    lin = node.get("lineage", {})
    bits = [f"{k}={lin[k]}" for k in ("task", "run_id", "seed", "steps") if lin.get(k) is not None]
    if lin.get("learner"):  # how the annexed skill was learnt: an RL run or a named tool
        bits.append(f"learnt by {lin['learner']}")
    if lin.get("replaces"):  # annex --force: the version it supersedes
        bits.append(f"replaces {lin['replaces']}")
    if node.get("missing"):
        bits.append("(not in this library)")
    if node.get("repeat"):
        bits.append("(shown above)")
    if node.get("retired"):  # out of service (optlib retire), kept in the file
        bits.append("(retired)")
    if lin.get("code_version"):
        bits.append(f"code={lin['code_version']}")
    # ┌─ : the line connects down to the option this parent led to.
    prefix = "   " * (depth - 1) + "┌─ " if depth else ""
    return safe_text(f"{prefix}{node['ref']}  {' '.join(bits)}".rstrip())


@click.command("lineage")
@click.argument("ref")
@db_option
@json_option
def lineage_cmd(ref: str, db: str | None, as_json: bool) -> None:
    """Show an option's ancestry as a tree, parents first (each above the option it led to)."""
    with open_library(db, write=False) as lib:
        tree = lib.lineage(ref)
    if as_json:
        # nested JSON as deep as the ancestry: room for a few frames per generation
        limit, stack, depth = sys.getrecursionlimit(), [(tree, 1)], 1
        while stack:
            node, d = stack.pop()
            depth = max(depth, d)
            stack.extend((p, d + 1) for p in node["parents"])
        sys.setrecursionlimit(max(limit, 4 * depth + 1000))
        try:  # indented, a deep tree's text would grow with the square of its depth
            emit_json(tree, indent=2 if depth <= 64 else None)
        finally:
            sys.setrecursionlimit(limit)
        return
    click.echo("\n".join(_lineage_lines(tree)))


def register(cli: click.Group) -> None:
    cli.add_command(lineage_cmd)
