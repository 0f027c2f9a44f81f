"""Retrieval commands: ``optlib index fit|show|roles|scale|continual``, ``optlib retrieve`` and
``optlib bench retrieval``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from typing import Any

import click

from optlib.cli._checks import TOP_P, check_png, count, int_list
from optlib.cli._common import db_option, emit_json, emit_table, json_option
from optlib.cli.bench import bench
from optlib.core.limits import (
    MAX_BENCH_KEYS,
    MAX_DIM,
    MAX_EPOCHS,
    MAX_INDEX_TASKS,
    MAX_LIBRARY_SIZE,
    MAX_REPEATS,
    MAX_SEED,
)
from optlib.envs.catalog import families

SPLITS = ("val", "unseen_seeds", "unseen_combos", "unseen_tasks")
_ENV = click.option(
    "--env",
    "env",
    required=True,
    type=click.Choice(families(), case_sensitive=False),
    help="Env family (also the index name).",
)


def _open(db: str | None, *, create: bool):
    from optlib.cli._common import open_library

    return open_library(db, write=create)  # fit writes; show and retrieve only read


def _split_rows(metrics: dict[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for split in SPLITS:
        m = metrics.get(split)
        if not m:
            continue
        rows.append(
            {
                "split": split,
                "tasks": m["tasks"],
                "recall": m["recall"],
                "precision": m["precision"],
                "full_recall": m["full_recall"],
                "mean_set": m["mean_set"],
                "mean_needed": m["mean_needed"],
                "set_ratio": m["set_ratio"],
                **_baseline_cols(m),
            }
        )
    return rows


def _baseline_cols(m: dict[str, Any]) -> dict[str, Any]:
    """The varying share and the goal-only lookup beside ours (fits before them had none)."""
    if "baselines" not in m:
        return {}
    look = m["baselines"]["goal_lookup"]
    return {
        "varying": m["varying_share"],
        "lookup_recall": look["recall"],
        "lookup_set": look["mean_set"],
        "ours_at_lookup_size": m["ours_at_lookup_size"]["recall"],
        "ece": m["calibration"]["ece"],
    }


@click.group("index")
def index_group() -> None:
    """The option index of an env: fit it, show it, measure it against distractors."""


_TASKS = count(1, MAX_INDEX_TASKS)
_EPOCHS = count(1, MAX_EPOCHS)
_SEED = count(0, MAX_SEED)


@index_group.command("fit")
@_ENV
@click.option(
    "--tasks", type=_TASKS, default=None, help="Training task instances (default per env)."
)
@click.option("--epochs", type=_EPOCHS, default=None, help="Training passes (default per env).")
@click.option("--seed", type=_SEED, default=0, show_default=True)
@click.option(
    "--dim", type=count(1, MAX_DIM), default=64, show_default=True, help="Key / query size."
)
@click.option("--eval-tasks", type=_TASKS, default=None, help="Instances per held-out split.")
@db_option
@json_option
def fit_cmd(
    env: str,
    tasks: int | None,
    epochs: int | None,
    seed: int,
    dim: int,
    eval_tasks: int | None,
    db: str | None,
    as_json: bool,
) -> None:
    """Train the env's index over the library's options (registers the built-in options if the
    library has none for it); store keys, query network and a run; print held-out figures."""
    import optlib

    with _open(db, create=True) as lib:
        m = optlib.fit_index(
            lib, env, tasks=tasks, epochs=epochs, seed=seed, dim=dim, eval_tasks=eval_tasks
        )
    if as_json:
        emit_json(m)
        return
    click.echo(
        f"index {m['index']}: {m['options']} options, {m['train_examples']} training instances, "
        f"default top-p {m['top_p']:g}, run {m['run_id']}"
    )
    emit_table(_split_rows(m))


@index_group.command("show")
@_ENV
@db_option
@json_option
def show_cmd(env: str, db: str | None, as_json: bool) -> None:
    """The stored index: options, default p and the metrics of its last fit."""
    from optlib.retrieval.index import load_index

    with _open(db, create=False) as lib:
        idx = load_index(lib, env)
        meta, _ = lib.load_index(idx.name)
    out = {
        "index": idx.name,
        "env": idx.env,
        "options": len(idx.refs),
        "dim": idx.model_cfg.dim,
        "default_top_p": idx.default_top_p,
        "run_id": meta.get("run_id"),
        "refs": idx.refs,
        "metrics": meta.get("metrics") or {},
    }
    if as_json:
        emit_json(out)
        return
    click.echo(
        f"index {out['index']} ({out['env']}): {out['options']} options, dim {out['dim']}, "
        f"default top-p {out['default_top_p']:g}, run {out['run_id']}"
    )
    emit_table(_split_rows(out["metrics"]))


@index_group.command("scale")
@_ENV
@click.option(
    "--sizes",
    default="15,100,1000",
    show_default=True,
    help=f"Library sizes (comma list, each at most {MAX_LIBRARY_SIZE}).",
)
@click.option(
    "--kind",
    type=click.Choice(["random", "copies", "realistic"]),
    default="random",
    show_default=True,
    help="Distractors: random keys, perturbed copies of the real options' keys, or a realistic "
    "library (older versions, annexed and perturbed copies, another family's options).",
)
@click.option("--tasks", type=_TASKS, default=2000, show_default=True)
@click.option("--epochs", type=_EPOCHS, default=20, show_default=True)
@click.option("--eval-tasks", type=_TASKS, default=300, show_default=True)
@click.option("--seed", type=_SEED, default=0, show_default=True)
@json_option
def scale_cmd(
    env: str,
    sizes: str,
    kind: str,
    tasks: int,
    epochs: int,
    eval_tasks: int,
    seed: int,
    as_json: bool,
) -> None:
    """Recall and set size of an index padded with distractor options, per library size
    (in memory: the library file is not touched)."""
    from optlib.core.errors import InvalidInputError
    from optlib.retrieval.scale import scale_experiment

    size_list = int_list("--sizes", sizes, 1, MAX_LIBRARY_SIZE)
    if kind == "realistic":
        from optlib.envs.catalog import family
        from optlib.retrieval.scale import realistic_experiment, realistic_minimum

        least = realistic_minimum(family(env))
        if min(size_list) < least:  # every size is checked before the first (slow) run
            raise InvalidInputError(
                f"--sizes: a realistic {env} library holds at least {least} options, "
                f"got {min(size_list)}"
            )
        runs = [
            realistic_experiment(
                env, size=n, tasks=tasks, epochs=epochs, eval_tasks=eval_tasks, seed=seed
            )
            for n in size_list
        ]
        rows = [{"size": r["size"], **row} for r in runs for row in r["rows"]]
        if as_json:
            emit_json({"env": env, "kind": kind, "runs": runs})
            return
        emit_table(
            rows,
            [
                "size",
                "stage",
                "split",
                "top_p",
                "recall",
                "redundant",
                "preferred",
                "mean_set",
                "mean_needed",
            ],
        )
        return
    res = scale_experiment(
        env,
        sizes=size_list,
        kind=kind,
        tasks=tasks,
        epochs=epochs,
        eval_tasks=eval_tasks,
        seed=seed,
    )
    if as_json:
        emit_json(res)
        return
    emit_table(
        res["rows"],
        [
            "size",
            "distractors",
            "top_p",
            "split",
            "recall",
            "full_recall",
            "mean_set",
            "mean_needed",
            "set_ratio",
            "distractors_retrieved",
        ],
    )


@index_group.command("continual")
@_ENV
@click.option(
    "--additions", type=count(1, 1000), default=100, show_default=True, help="Options to add."
)
@click.option("--tasks", type=_TASKS, default=2000, show_default=True)
@click.option("--epochs", type=_EPOCHS, default=20, show_default=True)
@click.option("--eval-tasks", type=_TASKS, default=300, show_default=True)
@click.option("--seed", type=_SEED, default=0, show_default=True)
@click.option("--png", type=click.Path(dir_okay=False), default=None, help="Write the curve.")
@json_option
def continual_cmd(
    env: str,
    additions: int,
    tasks: int,
    epochs: int,
    eval_tasks: int,
    seed: int,
    png: str | None,
    as_json: bool,
) -> None:
    """Held-out recall of the earlier options while options are added one at a time, each key
    fitted with the query network and the other keys frozen (in memory)."""
    if png is not None:
        check_png(png, "--png")
    from optlib.retrieval.continual import continual_experiment, plot_curves

    res = continual_experiment(
        env, additions=additions, tasks=tasks, epochs=epochs, eval_tasks=eval_tasks, seed=seed
    )
    if png:
        plot_curves([res], png)
    if as_json:
        emit_json(res)
        return
    step = max(1, additions // 10)
    emit_table(
        [r for r in res["rows"] if r["added"] % step == 0 or r["added"] == additions],
        [
            "added",
            "old_recall",
            "old_full_recall",
            "old_mean_set",
            "new_recall",
            "new_false_positive",
        ],
    )


@click.command("retrieve")
@_ENV
@click.option("--task", required=True, help="Task name (e.g. bridge).")
@click.option("--seed", type=_SEED, default=0, show_default=True, help="World seed.")
@click.option("--top-p", "top_p", type=float, default=None, help="Nucleus mass p in (0, 1].")
@click.option(
    "--top-k", "top_k", type=count(1, MAX_LIBRARY_SIZE), default=None, help="The k best options."
)
@click.option("--threshold", type=float, default=None, help="Every option with affinity >= X.")
@click.option(
    "--all-options",
    "all_options",
    is_flag=True,
    help="Every selected option, not one per role (duplicates included).",
)
@click.option(
    "--exclude",
    default="",
    help="Options never offered (comma list of names or refs); their roles are answered by "
    "their other options.",
)
@db_option
@json_option
def retrieve_cmd(
    env: str,
    task: str,
    seed: int,
    top_p: float | None,
    top_k: int | None,
    threshold: float | None,
    all_options: bool,
    exclude: str,
    db: str | None,
    as_json: bool,
) -> None:
    """The options retrieved for a task instance, with affinities: one option per role (options
    that do the same thing come back once, as the one with the best recorded evaluation
    success); ``needed`` (an oracle column, for inspection) marks the options (or roles) of the
    planner's shortest plan (default mode: top-p over roles at the index's calibrated p)."""
    import optlib
    from optlib.core import args
    from optlib.retrieval.topp import selection

    selection(top_p=top_p, top_k=top_k, threshold=threshold)  # bad p: error before opening
    names = args.names("--exclude", exclude)
    with _open(db, create=False) as lib:
        out = optlib.retrieve(
            lib,
            env,
            task,
            seed=seed,
            top_p=top_p,
            top_k=top_k,
            threshold=threshold,
            dedupe=not all_options,
            exclude=names,
        )
    if as_json:
        emit_json(out)
        return
    rows = out["retrieved"]
    for r in rows:
        r["needed"] = {True: "yes", False: "no", None: "?"}[r["needed"]]
    emit_table(rows, ["ref", "prob", "needed", "role", "members", "success"])


@index_group.command("roles")
@_ENV
@click.option("--all", "show_all", is_flag=True, help="Also the options alone in their role.")
@db_option
@json_option
def roles_cmd(env: str, show_all: bool, db: str | None, as_json: bool) -> None:
    """The roles of the env's index: options that do the same thing, of which retrieval returns
    one (``preferred``: the best recorded success; among equals the higher affinity decides at
    query time). ``source`` says where a role comes from: ``name`` (its name; versions share
    it), ``declared``, ``behaviour`` or ``keys`` (the index found its affinities to coincide
    with an option of that role)."""
    import numpy as np

    from optlib.retrieval.index import load_index

    with _open(db, create=False) as lib:
        idx = load_index(lib, env)
        recs = lib.role_records(idx.refs) if idx.refs else {}
    rt = idx.roles
    rows = []
    for g, role in enumerate(rt.names.tolist()):
        m = rt.members(g)
        if len(m) < 2 and not show_all:
            continue
        best = rt.pick(m, np.zeros(len(m), np.float32))
        for i in m.tolist():
            ref = idx.refs[i]
            s = rt.success[i]
            rows.append(
                {
                    "role": role,
                    "ref": ref,
                    "source": recs[ref]["source"],
                    "success": None if np.isnan(s) else float(s),
                    "preferred": i == best,
                    "evidence": recs[ref]["evidence"],
                }
            )
    out = {"index": idx.name, "options": len(idx.refs), "roles": len(rt.names), "rows": rows}
    if as_json:
        emit_json(out)
        return
    click.echo(f"index {idx.name}: {out['options']} options in {out['roles']} roles")
    emit_table(rows, ["role", "ref", "source", "success", "preferred"])


@bench.command("retrieval")
@click.option("--options", type=count(1, MAX_BENCH_KEYS), default=1_000_000, show_default=True)
@click.option("--dim", type=count(1, MAX_DIM), default=64, show_default=True)
@click.option(
    "--top-p",
    "top_p",
    type=TOP_P,  # a FloatRange lets nan through (every comparison with it is false)
    default=0.95,
    show_default=True,
)
@click.option("--repeats", type=count(1, MAX_REPEATS), default=30, show_default=True)
@click.option("--seed", type=count(0, MAX_SEED), default=0, show_default=True)
@json_option
def bench_retrieval(
    options: int, dim: int, top_p: float, repeats: int, seed: int, as_json: bool
) -> None:
    """Top-p latency over OPTIONS keys on one core (float32 exact and int8 backends)."""
    from optlib.core.errors import InvalidInputError
    from optlib.retrieval.bench import ONE_CORE_ENV

    if options < 1 or dim < 1 or repeats < 1:
        raise InvalidInputError("--options, --dim and --repeats must be >= 1")
    # BLAS thread pools are fixed at import, so measure in a child pinned to one thread
    env = {**os.environ, **ONE_CORE_ENV}
    cmd = [
        sys.executable,
        "-m",
        "optlib.retrieval.bench",
        "--options",
        str(options),
        "--dim",
        str(dim),
        "--top-p",
        str(top_p),
        "--repeats",
        str(repeats),
        "--seed",
        str(seed),
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise click.ClickException(
            f"bench retrieval failed: {proc.stderr.strip().splitlines()[-1:]}"
        )
    res = json.loads(proc.stdout)
    if as_json:
        emit_json(res)
        return
    rows = [{"backend": k, **v} for k, v in res["backends"].items() if "median_ms" in v]
    emit_table(
        rows, ["backend", "median_ms", "p90_ms", "min_ms", "mean_set", "same_set_as_float32"]
    )
    click.echo(f"target {res['target_ms']} ms: {'met' if res['meets_target'] else 'NOT met'}")


def register(cli: click.Group) -> None:
    cli.add_command(index_group)
    cli.add_command(retrieve_cmd)
