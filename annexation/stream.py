"""Task streams: the library grows as tasks come, and later tasks reuse what earlier ones learnt.

A stream file (TOML) lists tasks of one env family. For each task, in order, and for each seed:

1. **retrieve** the task's options from the seed's library (``retrieval = "planner"``: the
   recipe's options that the library holds, the oracle retrieval; ``"index"``: the env's
   retrieval index, top-p) plus the options annexed earlier in the stream (the thesis's first
   heuristic: a base policy learnt on task 1 is offered to task 2 as a new option);
2. **train** the augmented agent (those options + the base network) and store the run;
3. **baseline**: when annexed options were offered, train the same task with the same budget
   and seed without them (the base network has to learn the missing part again) - the
   forward-transfer comparison;
4. **annex** the run's base network (:func:`optlib.annexation.annex.annex`); a refusal
   (duplicate, no consistent subtask, unreliable option) is recorded, and the stream goes on.

At the end every trained agent is evaluated again with the final library's options
(**retention**). Each seed has its own library (``--db`` is seed 0's, the others go to
``OUT/seed-<s>.db``, which a rerun replaces only if this stream made them), seeded with the
env's pre-encoded options minus the stream's ``remove`` list (the options retrieval "misses"
all along). The stream's ``name`` names its output folder, so it is a plain name (no ``/``).
The shipped streams live in ``annexation/streams/`` (:func:`resolve_stream_file`).

Stream file::

    name = "craftworld-stream"
    env = "craftworld"
    remove = ["use_workshop0"]          # never in the stream's libraries
    [defaults]                          # any task key; these are the built-in defaults
    steps = 40000
    [[task]]
    task = "plank"
    [[task]]
    task = "hammer"

Task keys: ``task`` (required), ``steps``, ``options`` (explicit list instead of retrieval),
``retrieval`` (planner | index), ``top_p``, ``annex`` (bool), ``abstraction`` (none |
held-object), ``baseline`` (bool), ``relocate_after_option`` (bool), ``mode`` (teleport |
primitive), ``eval_episodes``, ``window``, ``log_every``, ``num_envs``, ``name`` (the annexed
option's name), ``preset`` (a named set of ``AgentConfig`` overrides: thesis | tuned, applied
before ``config``), ``config`` (a table of any other ``AgentConfig`` field).
"""

from __future__ import annotations

import json
import math
import re
import time
import tomllib
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from optlib.adaptation.config import PRESETS, preset
from optlib.adaptation.neural_option import load_option
from optlib.annexation.annex import ABSTRACTIONS, AnnexError, AnnexSettings, annex
from optlib.annexation.segments import SplitError
from optlib.core import limits
from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.core.jsonable import to_jsonable
from optlib.core.progress import progress

TASK_KEYS = {
    "task": str,
    "steps": int,
    "options": list,
    "retrieval": str,
    "top_p": float,
    "annex": bool,
    "abstraction": str,
    "baseline": bool,
    "relocate_after_option": bool,
    "mode": str,
    "eval_episodes": int,
    "window": int,
    "log_every": int,
    "name": str,
    "num_envs": int,
    "config": dict,
    "preset": str,
    "learner": str,
}


@dataclass
class TaskSpec:
    """One task of a stream (see the module docstring for the keys)."""

    task: str
    steps: int = 40_000
    options: list[str] | None = None
    retrieval: str = "planner"
    top_p: float = 0.9
    annex: bool = True
    abstraction: str = "none"
    baseline: bool = True
    relocate_after_option: bool = True
    mode: str = "teleport"
    eval_episodes: int = 100
    window: int = 2_000
    log_every: int = 1_000
    name: str | None = None
    num_envs: int = 10
    config: dict[str, Any] = field(default_factory=dict)
    """Any other field of adaptation's ``AgentConfig`` (e.g. ``{base_lr = 1e-3}``)."""
    preset: str = "thesis"
    """Named ``AgentConfig`` overrides (``adaptation.config.PRESETS``), applied before ``config``."""
    learner: str = "rl"
    """How the task's base network is learnt: ``rl`` (adaptation's augmented agent) or
    ``imitation`` (DAgger on the env's pre-encoded options, :mod:`optlib.annexation.imitation`:
    a demonstrated skill to annex, when the point is what later tasks do with it)."""


@dataclass
class StreamSpec:
    """A parsed, validated stream file."""

    name: str
    env: str
    tasks: list[TaskSpec]
    remove: list[str] = field(default_factory=list)
    path: str = ""
    index: dict[str, Any] = field(default_factory=dict)
    """``[index]``: budget of the retrieval index fitted when a task uses ``retrieval="index"``
    (``tasks``, ``epochs``, ``eval_tasks``)."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


STREAMS_DIR = Path(__file__).resolve().parent / "streams"
"""The shipped stream files (package data; ``experiments/*.toml`` in the checkout link here)."""

_STREAM_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+\-]{0,127}")
"""The option-name rule (``library.store.check_name``) without ``/`` and ``:``: a stream's name
is the folder ``runs/stream/<name>``, so it must never be a path of its own."""

INDEX_KEYS = {
    "tasks": (1, limits.MAX_INDEX_TASKS),
    "epochs": (1, limits.MAX_EPOCHS),
    "eval_tasks": (1, limits.MAX_INDEX_TASKS),
}
"""The keys of a stream's ``[index]`` table and their ranges."""


def packaged_streams() -> list[str]:
    """The names of the shipped streams (``optlib stream NAME`` runs one from anywhere)."""
    return sorted(f.stem for f in STREAMS_DIR.glob("*.toml"))


def resolve_stream_file(path: str | Path) -> Path:
    """``path`` if it is a file; else the shipped stream it names (``craftworld-stream``, or
    ``experiments/craftworld-stream.toml`` outside the checkout); else :class:`NotFoundError`."""
    p = Path(path)
    if p.is_file():
        return p
    # Only a bare name or the documented experiments/ path falls back: a typo in some other
    # folder must not silently run a shipped stream instead.
    if not p.exists() and (
        len(p.parts) == 1 or (len(p.parts) == 2 and p.parts[0] == "experiments")
    ):
        stem = p.name[: -len(".toml")] if p.name.endswith(".toml") else p.name
        shipped = STREAMS_DIR / f"{stem}.toml"
        if shipped.is_file():
            return shipped
    known = ", ".join(packaged_streams())
    raise NotFoundError(f"stream file {p} does not exist (shipped streams: {known})")


def check_stream_name(name: Any) -> str:
    """A stream's name: letters, digits and ``_ . - +`` (it names the output folder)."""
    if not isinstance(name, str) or not _STREAM_NAME_RE.fullmatch(name):
        raise InvalidInputError(
            f"invalid stream name {name!r} (letters, digits and _ . - +, at most 128; "
            "no '/' - it names the folder runs/stream/<name>)"
        )
    return name


def _table(value: Any, what: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise InvalidInputError(f"{what} must be a table, got {value!r}")
    return value


def _check_task(spec: TaskSpec, env: str, where: str) -> None:
    """Everything about one task that can be checked before the stream's first step."""
    from optlib.adaptation.config import validate_for_env
    from optlib.library.store import check_name

    if not (math.isfinite(spec.top_p) and 0.0 < spec.top_p <= 1.0):
        raise InvalidInputError(f"{where}: top_p must be in (0, 1], got {spec.top_p}")
    if not 1 <= spec.steps <= limits.MAX_STEPS:
        raise InvalidInputError(f"{where}: steps must be in [1, {limits.MAX_STEPS}]")
    if spec.name is not None:
        try:
            check_name(spec.name)
        except InvalidInputError as exc:
            raise InvalidInputError(f"{where}: {exc}") from None
    if spec.options is not None and not all(isinstance(o, str) for o in spec.options):
        raise InvalidInputError(f"{where}: options must be a list of option names")
    # The task's agent config, as _train builds it (range, NaN and env checks of every field).
    try:
        validate_for_env(_config(env, spec, [], 0))
    except (InvalidInputError, NotFoundError) as exc:
        raise InvalidInputError(f"{where}: {exc}") from None


def load_stream(path: str | Path) -> StreamSpec:
    """Read and validate a stream file; :class:`InvalidInputError` names the bad entry.

    Everything is checked here, before any library is touched: a bad value in the last task
    must not surface after the first tasks have trained and stored their runs.
    """
    from optlib.envs.catalog import family

    p = resolve_stream_file(path)
    try:
        raw = tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InvalidInputError(f"stream file {p} is not valid TOML: {exc}") from None
    except OSError as exc:
        raise InvalidInputError(f"cannot read stream file {p}: {exc.strerror}") from None
    unknown = sorted(
        set(raw) - {"name", "env", "remove", "defaults", "task", "description", "index"}
    )
    if unknown:
        raise InvalidInputError(f"stream file {p}: unknown key(s) {', '.join(unknown)}")
    env = raw.get("env")
    if not isinstance(env, str):
        raise InvalidInputError(f"stream file {p}: 'env' (craftworld or kitchen) is required")
    api = family(env)
    name = raw.get("name", p.stem)
    try:
        check_stream_name(name)
    except InvalidInputError as exc:
        raise InvalidInputError(f"stream file {p}: {exc}") from None
    if not isinstance(raw.get("description", ""), str):
        raise InvalidInputError(f"stream file {p}: description must be a string")
    defaults = _table(raw.get("defaults", {}), f"stream file {p}: [defaults]")
    tasks_raw = raw.get("task", [])
    if not isinstance(tasks_raw, list) or not tasks_raw:
        raise InvalidInputError(f"stream file {p}: needs at least one [[task]]")
    known_tasks = set(api.task_names())
    known_options = set(api.option_names())
    remove = raw.get("remove", [])
    if not isinstance(remove, list) or not all(isinstance(o, str) for o in remove):
        raise InvalidInputError(f"stream file {p}: remove must be a list of option names")
    for o in remove:
        if o not in known_options:
            raise InvalidInputError(f"stream file {p}: remove lists unknown {env} option {o!r}")
    tasks = []
    for i, t in enumerate(tasks_raw):
        where = f"stream file {p}, task {i + 1}"
        merged = {**defaults, **_table(t, where)}
        for k, v in merged.items():
            if k not in TASK_KEYS:
                raise InvalidInputError(f"{where}: unknown key {k!r}")
            typ = TASK_KEYS[k]
            if typ is float and isinstance(v, int) and not isinstance(v, bool):
                v = float(v)
            if not isinstance(v, typ) or (typ in (int, float) and isinstance(v, bool)):
                raise InvalidInputError(f"{where}: {k} must be {typ.__name__}, got {v!r}")
            merged[k] = v
        if "task" not in merged:
            raise InvalidInputError(f"{where}: 'task' is required")
        spec = TaskSpec(**merged)
        if spec.task not in known_tasks:
            raise InvalidInputError(f"{where}: unknown {env} task {spec.task!r}")
        if spec.preset not in PRESETS:
            raise InvalidInputError(f"{where}: preset must be one of {', '.join(PRESETS)}")
        if spec.learner not in ("rl", "imitation"):
            raise InvalidInputError(f"{where}: learner must be rl or imitation")
        if spec.retrieval not in ("planner", "index"):
            raise InvalidInputError(f"{where}: retrieval must be planner or index")
        if spec.abstraction not in ABSTRACTIONS:
            raise InvalidInputError(
                f"{where}: abstraction must be one of {', '.join(ABSTRACTIONS)}"
            )
        if spec.steps <= 0 or spec.window <= 0 or spec.log_every <= 0:
            raise InvalidInputError(f"{where}: steps, window and log_every must be positive")
        _check_task(spec, env, where)
        for o in spec.options or []:
            if o in remove:
                raise InvalidInputError(f"{where}: option {o!r} is in the stream's remove list")
        tasks.append(spec)
    index = dict(_table(raw.get("index", {}), f"stream file {p}: [index]"))
    bad = sorted(set(index) - set(INDEX_KEYS))
    if bad:
        raise InvalidInputError(f"stream file {p}: unknown [index] key(s) {', '.join(bad)}")
    for k, v in index.items():
        lo, hi = INDEX_KEYS[k]
        if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
            raise InvalidInputError(f"stream file {p}: [index] {k} must be in [{lo}, {hi}]")
    return StreamSpec(name, env, tasks, list(remove), str(p), index)


# -- libraries --------------------------------------------------------------------------------


def prepare_library(lib: Any, env: str, remove: Sequence[str]) -> int:
    """Add the env's pre-encoded options (minus ``remove``) that ``lib`` lacks; return how many.

    A library that already holds a removed option (e.g. one made by ``optlib init``) keeps it:
    versions are immutable, so the stream *hides* it instead (:func:`retrieve_options` never
    offers a hidden name), which is what "retrieval missed it" means to the agent.
    """
    from optlib.envs.builtins import builtin_specs
    from optlib.library.builtins import register_options

    return register_options(lib, builtin_specs([env], exclude=remove))


def _recipe_options(env: str, task: str, seed: int) -> list[str]:
    """The options of the task's shortest recipe (the planner's) on the seed's first world."""
    from optlib.envs.catalog import family

    api = family(env)
    e = api.make_env(task)
    e.reset(seed=seed * 1000)
    plans = api.plan(task, e.unwrapped.state)
    return list(dict.fromkeys(plans[0])) if plans else []


def retrieve_options(
    lib: Any, env: str, spec: TaskSpec, seed: int, hidden: Sequence[str] = ()
) -> tuple[list[str], dict]:
    """The option names task ``spec`` gets from ``lib`` before the stream's annexed ones.

    ``hidden`` names (the stream's removed options) are never offered, even if the library
    holds them.
    """
    hide = set(hidden)
    held = {r.name for r in lib.find(env=env)} - hide
    if spec.options is not None:
        missing = [o for o in spec.options if o not in held]
        if missing:
            raise NotFoundError(
                f"task {spec.task}: options not in the library (or removed by the stream): {missing}"
            )
        return list(spec.options), {"mode": "explicit"}
    if spec.retrieval == "planner":
        recipe = _recipe_options(env, spec.task, seed)
        return [o for o in recipe if o in held], {"mode": "planner", "recipe": recipe}
    from optlib.retrieval.index import retrieve

    got = retrieve(lib, env, spec.task, seed=seed * 1000, top_p=spec.top_p)
    probs = {r.name: float(r.prob) for r in got}
    names = [r.name for r in got if r.name not in hide]
    return names, {"mode": "index", "top_p": spec.top_p, "probabilities": probs}


def ensure_index(lib: Any, env: str, settings: dict[str, Any], seed: int) -> dict[str, Any]:
    """Fit the env's retrieval index over the library's options unless it has one."""
    from optlib.retrieval.index import fit_index

    try:
        lib.load_index(env)
        return {"fitted": False, "reason": "exists"}
    except NotFoundError:
        pass
    kw = {k: settings[k] for k in ("tasks", "epochs", "eval_tasks") if k in settings}
    metrics = fit_index(lib, env, seed=seed, **kw)
    return {"fitted": True, **{k: v for k, v in metrics.items() if isinstance(v, (int, float))}}


# -- one task ---------------------------------------------------------------------------------


def success_curve(curve: Sequence[dict[str, float]]) -> list[tuple[int, float]]:
    return [
        (int(r["step"]), float(r.get("success_rate", math.nan)))
        for r in curve
        if np.isfinite(r.get("success_rate", math.nan))
    ]


def steps_to_success(curve: Sequence[dict[str, float]], level: float = 0.9) -> int | None:
    """The first logged step whose windowed success rate reached ``level`` (None: never)."""
    for step, s in success_curve(curve):
        if s >= level:
            return step
    return None


def _config(env: str, spec: TaskSpec, options: list[str], seed: int):
    import dataclasses

    from optlib.adaptation.config import AgentConfig, for_env

    kw: dict[str, Any] = dict(
        task=spec.task,
        total_steps=spec.steps,
        mode=spec.mode,
        relocate_after_option=spec.relocate_after_option,
        eval_episodes=spec.eval_episodes,
        window=spec.window,
        log_every=spec.log_every,
        checkpoint_every=0,
        num_envs=spec.num_envs,
    )
    kw.update(preset(spec.preset, env))
    known = {f.name for f in dataclasses.fields(AgentConfig)}
    for k in spec.config:
        if k not in known or k in ("env", "task", "options", "base", "seed"):
            raise InvalidInputError(f"task {spec.task}: config key {k!r} is not settable here")
    kw.update(spec.config)
    return for_env(env, options=options, base=True, seed=seed, **kw)


def _train(lib: Any, env: str, spec: TaskSpec, names: list[str], seed: int):
    from optlib.annexation.training import train_with_options

    opts = {n: load_option(lib, n, seed=seed) for n in names}
    cfg = _config(env, spec, names, seed)
    trainer, result = train_with_options(cfg, opts)
    return trainer, result


def _imitation_run(lib: Any, env: str, spec: TaskSpec, names: list[str], seed: int) -> int:
    from optlib.annexation.imitation import add_imitation_run

    return add_imitation_run(lib, env=env, task=spec.task, had=names, seed=seed)


def _store_run(lib: Any, env: str, task: str, result: Any, seed: int, kind: str = "train") -> int:
    return lib.add_run(
        kind=kind,
        env=env,
        task=task,
        config=result.config,
        metrics={**result.metrics, "curve": result.curve},
        seed=seed,
        artifacts=result.artifacts,
    )


def _used(choice_counts: dict[str, int], threshold: float = 0.01) -> list[str]:
    total = sum(choice_counts.values()) or 1
    return [k for k, v in choice_counts.items() if v / total >= threshold]


def run_seed(
    spec: StreamSpec, seed: int, lib_path: Path, out: Path, *, quiet: bool = True
) -> dict[str, Any]:
    """One seed of the stream on the library at ``lib_path``; returns its per-task rows."""
    from optlib.library.store import OptionLibrary

    rows: list[dict[str, Any]] = []
    annexed: list[str] = []
    trainers = []
    with OptionLibrary.open(lib_path) as lib:
        prepare_library(lib, spec.env, spec.remove)
        index_info = None
        if any(t.retrieval == "index" for t in spec.tasks):
            index_info = ensure_index(lib, spec.env, spec.index, seed)
        baseline_cache: dict[tuple, Any] = {}
        for k, t in enumerate(spec.tasks):
            t0 = time.perf_counter()
            retrieved, rinfo = retrieve_options(lib, spec.env, t, seed, spec.remove)
            offered = [a for a in annexed if a not in retrieved]
            names = retrieved + offered
            if t.learner == "imitation":
                trainer, result = None, None
                run_id = _imitation_run(lib, spec.env, t, names, seed)
                m: dict[str, Any] = {"steps": 0, "eval_base_frac": 1.0, "eval_segments": 1}
            else:
                trainer, result = _train(lib, spec.env, t, names, seed)
                run_id = _store_run(lib, spec.env, t.task, result, seed)
                m = result.metrics
            trainers.append((t, trainer, names))
            row: dict[str, Any] = {
                "seed": seed,
                "index": k,
                "task": t.task,
                "learner": t.learner,
                "run": run_id,
                "options": names,
                "retrieval": rinfo,
                "annexed_offered": [a for a in annexed if a in names],
                "annexed_retrieved": [a for a in annexed if a in retrieved],
                "steps": int(m["steps"]),
                "final_success": m.get("final_success_rate"),
                "eval_success": m.get("eval_success_rate"),
                "eval_base_frac": m.get("eval_base_frac"),
                "steps_to_0.9": steps_to_success(result.curve) if result else None,
                "curve": success_curve(result.curve) if result else [],
                "options_used": _used(m.get("choice_counts", {})),
                "choice_counts": m.get("choice_counts", {}),
            }
            # Forward transfer: the same task without the stream's annexed options.
            if t.baseline and row["annexed_offered"] and t.learner == "rl":
                base_names = [n for n in names if n not in annexed]
                key = (t.task, tuple(base_names), seed, t.steps)
                if key not in baseline_cache:
                    _, bres = _train(lib, spec.env, t, base_names, seed)
                    bid = _store_run(lib, spec.env, t.task, bres, seed, kind="baseline")
                    baseline_cache[key] = (bid, bres)
                bid, bres = baseline_cache[key]
                row["baseline"] = {
                    "run": bid,
                    "options": base_names,
                    "final_success": bres.metrics.get("final_success_rate"),
                    "eval_success": bres.metrics.get("eval_success_rate"),
                    "steps_to_0.9": steps_to_success(bres.curve),
                    "curve": success_curve(bres.curve),
                }
                row["transfer_ratio"] = _ratio(
                    row["steps_to_0.9"], row["baseline"]["steps_to_0.9"], t.steps
                )
            # Annex the base network (if it did anything) for the tasks after this one.
            if t.annex and m.get("eval_base_frac", 0) and m.get("eval_segments", 0):
                try:
                    rep = annex(
                        lib,
                        run_id,
                        name=t.name,
                        abstraction=t.abstraction,
                        settings=AnnexSettings(seed=seed, key_top_p=t.top_p),
                        hidden=spec.remove,
                    )
                    row["annex"] = {
                        "status": "annexed",
                        "options": [_annex_row(o) for o in rep["options"]],
                    }
                    annexed += [o["name"] for o in rep["options"] if o["name"] not in annexed]
                except (AnnexError, SplitError) as exc:
                    row["annex"] = {"status": "refused", "reason": str(exc)}
            else:
                row["annex"] = {"status": "skipped", "reason": "the base network was not used"}
            row["library_size"] = len(lib.find(env=spec.env))
            row["seconds"] = time.perf_counter() - t0
            rows.append(row)
            if not quiet:
                _echo_row(row)
        # Retention: every agent again, with the final library's options.
        for (t, trainer, names), row in zip(trainers, rows, strict=True):
            if trainer is None:  # an imitation task has no agent to evaluate again
                row["final_library_success"] = row["retention"] = None
                continue
            trainer.options = [load_option(lib, n, seed=seed) for n in names]
            ev, _ = trainer.evaluate(t.eval_episodes)
            own = row["eval_success"]
            row["final_library_success"] = ev["eval_success_rate"]
            row["retention"] = (
                ev["eval_success_rate"] / own if own and np.isfinite(own) and own > 0 else None
            )
        for r in lib.runs(kind=STREAM_RUN_KIND):
            if r.status == "running" and r.config.get("stream") == spec.name:
                lib.update_run(r.id, status="finished", metrics={"tasks": len(rows)})
    return {"seed": seed, "library": str(lib_path), "index": index_info, "tasks": rows}


def _ratio(a: int | None, b: int | None, budget: int) -> float | None:
    """steps-to-0.9 with the grown library / without it (never-reached counts as the budget)."""
    if a is None and b is None:
        return None
    return (a if a is not None else budget) / (b if b is not None else budget)


def _annex_row(o: dict[str, Any]) -> dict[str, Any]:
    keep = (
        "ref",
        "name",
        "effect",
        "initiation",
        "termination",
        "max_steps",
        "success_training_starts",
        "success_random_starts",
        "duplicate_of",
        "key",
    )
    return {k: o.get(k) for k in keep}


def _echo_row(row: dict[str, Any]) -> None:
    import click

    b = row.get("baseline")
    extra = f" baseline steps-to-0.9 {b['steps_to_0.9']}" if b else ""
    succ = row["eval_success"]
    click.echo(
        f"seed {row['seed']} task {row['task']} ({row['learner']}): success "
        f"{'-' if succ is None else f'{succ:.2f}'}, "
        f"steps-to-0.9 {row['steps_to_0.9']}{extra}, annex {row['annex']['status']}, "
        f"library {row['library_size']}",
        err=True,
    )


# -- the stream -------------------------------------------------------------------------------


def run_stream(
    path: str | Path,
    *,
    db: str | Path | None = None,
    seeds: int = 1,
    out: str | Path | None = None,
    quiet: bool = True,
    workers: int = 1,
) -> dict[str, Any]:
    """Run the stream file at ``path`` for ``seeds`` seeds; write ``OUT/stream.json`` + report.

    ``workers > 1`` runs the seeds in that many processes (the results do not depend on it).

    Seed 0 grows the library at ``db`` (created if missing, never replaced; default
    ``OUT/seed-0.db``), seed ``s > 0`` a fresh ``OUT/seed-<s>.db``. A rerun replaces those
    ``OUT`` libraries only if this stream created them; any other file there is refused.
    Everything is validated before the first library is touched. Returns the stream's results
    with the summary that :func:`summarise` computes (also printed by ``optlib stream``).
    """
    spec = load_stream(path)
    for what, v, hi in (
        ("--seeds", seeds, limits.MAX_SEEDS),
        ("--workers", workers, limits.MAX_WORKERS),
    ):
        if isinstance(v, bool) or not isinstance(v, int):
            raise InvalidInputError(f"{what} must be an integer, got {v!r}")
        if v < 1:
            raise InvalidInputError(f"{what} must be at least 1, got {v}")
        if v > hi:
            raise InvalidInputError(f"{what} must be at most {hi}, got {v}")
    out_dir = Path(out) if out is not None else Path("runs") / "stream" / spec.name
    if out_dir.exists() and not out_dir.is_dir():
        raise InvalidInputError(f"output folder {out_dir} is a file")
    lib_paths, owned = _library_paths(spec, db, seeds, out_dir)
    _check_explicit_options(spec, db if seeds == 1 else None)
    out_dir.mkdir(parents=True, exist_ok=True)
    for s in owned:
        _fresh_stream_library(spec, s, lib_paths[s])
    t0 = time.perf_counter()
    if int(workers) == 1 or int(seeds) == 1:
        results = [
            run_seed(spec, s, lib_paths[s], out_dir, quiet=quiet)
            for s in progress(range(int(seeds)), desc=f"stream {spec.name}")
        ]
    else:
        # Seeds are independent (each has its own library file): one process per seed.
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(max_workers=int(workers), mp_context=ctx) as pool:
            futures = [
                pool.submit(run_seed, spec, s, lib_paths[s], out_dir, quiet=True)
                for s in range(int(seeds))
            ]
            bar = progress(total=len(futures), desc=f"stream {spec.name}")
            results = []
            for f in futures:  # in seed order
                results.append(f.result())
                bar.update(1)
            bar.close()
    doc = {
        "stream": spec.to_dict(),
        "seeds": int(seeds),
        "seconds": time.perf_counter() - t0,
        "results": results,
    }
    doc["summary"] = summarise(doc)
    (out_dir / "stream.json").write_text(json.dumps(to_jsonable(doc), indent=1))
    doc["report"] = write_report(out_dir)
    return doc


STREAM_RUN_KIND = "stream"
"""The run that marks a library as made by a stream (its config names the stream): a rerun
replaces a library in ``OUT`` only if it carries this stream's mark."""


def _is_memory(db: str | Path | None) -> bool:
    return db is not None and str(db) == ":memory:"


def _made_by(path: Path, name: str) -> bool:
    """Whether the library file at ``path`` was created by the stream ``name``."""
    from optlib.core.errors import OptlibError
    from optlib.library.store import OptionLibrary

    try:
        with OptionLibrary.open(path, readonly=True) as lib:
            return any(r.config.get("stream") == name for r in lib.runs(kind=STREAM_RUN_KIND))
    except OptlibError:  # not a library (or not one we can read): certainly not ours
        return False


def _library_paths(
    spec: StreamSpec, db: str | Path | None, seeds: int, out_dir: Path
) -> tuple[list[Path], list[int]]:
    """Each seed's library path, and the seeds whose library the stream makes afresh in OUT.

    Refuses (before anything is written) a ``db`` that cannot be opened or created, a ``db``
    that is one of the stream's own per-seed files, and an existing per-seed file that this
    stream did not create.
    """
    paths = [out_dir / f"seed-{s}.db" for s in range(seeds)]
    owned = list(range(seeds))
    if db is not None:
        paths[0], owned = Path(db), owned[1:]
        if not _is_memory(db):
            own = {paths[s].resolve(): s for s in owned}
            if paths[0].resolve() in own:
                raise InvalidInputError(
                    f"--db {db} is the stream's own library of seed {own[paths[0].resolve()]}, "
                    "which a run makes afresh: give another --db or --out"
                )
            _check_user_library(paths[0])  # checked now; grown later, never replaced
    for s in owned:
        p = paths[s]
        if (p.exists() or p.is_symlink()) and not (p.is_file() and _made_by(p, spec.name)):
            raise InvalidInputError(
                f"{p} exists and was not made by stream {spec.name!r}: remove it or give "
                "another --out (a stream only replaces the libraries it created)"
            )
    return paths, owned


def _check_user_library(path: Path) -> None:
    """The user's library must open (or be creatable) now, not after the first task trained."""
    from optlib.library.errors import LibraryFileError, SchemaVersionError
    from optlib.library.store import OptionLibrary

    if path.exists():
        # Read-only first: a read-write open would switch a foreign SQLite file to WAL before
        # finding it is not a library. A version error means it is one (older: the read-write
        # open migrates it, as the stream would; newer: that open refuses it too).
        try:
            OptionLibrary.open(path, readonly=True).close()
        except SchemaVersionError:
            OptionLibrary.open(path, create=False).close()
    elif not path.parent.is_dir():
        raise LibraryFileError(f"cannot create library {path}: folder {path.parent} does not exist")


def _fresh_stream_library(spec: StreamSpec, seed: int, path: Path) -> None:
    """(Re)create the seed's library in OUT with this stream's mark (a rerun starts afresh)."""
    from optlib.library.store import OptionLibrary

    for f in (path, Path(f"{path}-wal"), Path(f"{path}-shm")):
        f.unlink(missing_ok=True)
    with OptionLibrary.open(path) as lib:
        lib.add_run(
            kind=STREAM_RUN_KIND,
            env=spec.env,
            task=None,
            config={"stream": spec.name, "file": spec.path, "seed": seed},
            seed=seed,
            status="running",
        )


def _check_explicit_options(spec: StreamSpec, db: str | Path | None) -> None:
    """A task's explicit ``options`` must be in its library before it runs: checked now for the
    tasks that no earlier task can have annexed an option for."""
    from optlib.envs.catalog import family
    from optlib.library.store import OptionLibrary

    held = set(family(spec.env).option_names())
    if db is not None and not _is_memory(db) and Path(db).exists():
        with OptionLibrary.open(db, readonly=True) as lib:
            held |= {r.name for r in lib.find(env=spec.env)}
    held -= set(spec.remove)
    for t in spec.tasks:
        if t.options is not None:
            missing = [o for o in t.options if o not in held]
            if missing:
                raise NotFoundError(
                    f"task {t.task}: options not in the library (or removed by the stream): "
                    f"{missing}"
                )
        if t.annex:  # later tasks may name what this one annexes: known only then
            return


def _mean(xs: Sequence[float | None]) -> float | None:
    v = [float(x) for x in xs if x is not None and np.isfinite(x)]
    return float(np.mean(v)) if v else None


def _s_at(curve: Sequence[Sequence[float]], level: float, budget: int) -> int:
    """First logged step of a stored (step, success) curve at ``level`` (else the budget)."""
    return next((int(st) for st, v in curve if v is not None and v >= level), budget)


def steps_to_stay(curve: Sequence[Sequence[float]], level: float, budget: int) -> int:
    """First logged step of a stored (step, success) curve from which it stays >= ``level``.

    Where every early window is a success (a task whose failures are timeouts: its first
    windows hold only the quick, successful episodes), first reaching a level says nothing;
    holding it to the end of training does. Never (the last window below): the budget.
    """
    out = budget
    for st, v in reversed(list(curve)):
        if v is None or not v >= level:
            break
        out = int(st)
    return out


def _size(xs: Sequence[int]) -> int | float | None:
    return int(xs[0]) if xs and len(set(xs)) == 1 else _mean(xs)


def _round(x: float | None) -> int | None:
    return None if x is None else int(round(x))


def annex_outcomes(doc: dict[str, Any]) -> list[str]:
    """One line per seed and task: what annexation did (the options, or why not)."""
    lines = []
    for res in doc["results"]:
        for r in res["tasks"]:
            a = r["annex"]
            if a["status"] == "annexed":
                what = ", ".join(
                    f"{o['ref']} ({o['effect']}; success {o['success_training_starts']:.2f} "
                    f"from training starts, {o['success_random_starts']:.2f} from random)"
                    for o in a["options"]
                )
            else:
                what = a.get("reason", "")
            lines.append(f"seed {r['seed']} {r['task']}: {a['status']}: {what}")
    return lines


def summarise(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per task of the stream, averaged over seeds (the table ``optlib stream`` prints)."""
    results = doc["results"]
    n_tasks = len(doc["stream"]["tasks"])
    table = []
    for k in range(n_tasks):
        rows = [r["tasks"][k] for r in results]
        budget = doc["stream"]["tasks"][k]["steps"]
        rl = [r for r in rows if r.get("learner", "rl") == "rl"]
        with_b = [r for r in rows if r.get("baseline")]

        def s90(r: dict, budget: int = budget) -> int:
            return r["steps_to_0.9"] if r["steps_to_0.9"] is not None else budget

        table.append(
            {
                "task": rows[0]["task"],
                "learner": rows[0].get("learner", "rl"),
                "seeds": len(rows),
                "success": _mean([r["eval_success"] for r in rows]),
                "steps_to_0.9": _round(_mean([s90(r) for r in rl])),
                "reached_0.9": sum(r["steps_to_0.9"] is not None for r in rl),
                "baseline_steps_to_0.9": _round(_mean([s90(r["baseline"]) for r in with_b]))
                if with_b
                else None,
                "baseline_reached_0.9": sum(
                    r["baseline"]["steps_to_0.9"] is not None for r in with_b
                )
                if with_b
                else None,
                "transfer_ratio": _mean([r.get("transfer_ratio") for r in with_b])
                if with_b
                else None,
                "steps_to_0.5": _round(_mean([_s_at(r["curve"], 0.5, budget) for r in rl])),
                "baseline_steps_to_0.5": _round(
                    _mean([_s_at(r["baseline"]["curve"], 0.5, budget) for r in with_b])
                )
                if with_b
                else None,
                "stays_0.9": _round(_mean([steps_to_stay(r["curve"], 0.9, budget) for r in rl])),
                "baseline_stays_0.9": _round(
                    _mean([steps_to_stay(r["baseline"]["curve"], 0.9, budget) for r in with_b])
                )
                if with_b
                else None,
                "baseline_success": _mean([r["baseline"]["eval_success"] for r in with_b])
                if with_b
                else None,
                "retention": _mean([r.get("retention") for r in rows]),
                # a count: printed as one where every seed's library has the same size
                "library_size": _size([r["library_size"] for r in rows]),
                "annexed": sum(r["annex"]["status"] == "annexed" for r in rows),
                "annexed_used": sum(
                    any(a in r["options_used"] for a in r["annexed_offered"]) for r in rows
                ),
                "options_used": sorted({o for r in rows for o in r["options_used"]}),
            }
        )
    return table


TABLE_COLUMNS = (
    "task",
    "learner",
    "seeds",
    "success",
    "baseline_success",
    "steps_to_0.9",
    "baseline_steps_to_0.9",
    "transfer_ratio",
    "steps_to_0.5",
    "baseline_steps_to_0.5",
    "stays_0.9",
    "baseline_stays_0.9",
    "retention",
    "library_size",
    "annexed",
    "annexed_used",
    "options_used",
)


def write_report(out: str | Path) -> dict[str, Any]:
    """Write ``report.md`` (the table) and PNG plots from ``OUT/stream.json``; return paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from optlib.cli._common import format_table

    out = Path(out)
    f = out / "stream.json"
    if not f.is_file():
        raise NotFoundError(f"no stream results at {f} (run `optlib stream FILE --out {out}`)")
    try:
        doc = json.loads(f.read_text())
    except json.JSONDecodeError as exc:
        raise InvalidInputError(f"{f} is not valid JSON: {exc}") from None
    table = summarise(doc)
    name = doc["stream"]["name"]
    tasks = [r["task"] for r in table]
    x = np.arange(len(tasks))
    files = {}

    # 1. Forward transfer: steps to 0.9 success (first reached; held to the end), grown library
    # vs without the annexed options.
    fig, axes = plt.subplots(1, 2, figsize=(2.6 + 2.8 * len(tasks), 3.6))
    for ax, key, ylabel in (
        (axes[0], "steps_to_0.9", "training steps to 0.9 success"),
        (axes[1], "stays_0.9", "steps until success stays >= 0.9"),
    ):
        grown = [_seed_vals(doc, k, key) for k in range(len(tasks))]
        base = [_seed_vals(doc, k, key, baseline=True) for k in range(len(tasks))]
        ax.bar(
            x - 0.2,
            [np.mean(g) if g else 0 for g in grown],
            0.4,
            yerr=[np.std(g) if g else 0 for g in grown],
            label="grown library",
        )
        ax.bar(
            x + 0.2,
            [np.mean(b) if b else 0 for b in base],
            0.4,
            yerr=[np.std(b) if b else 0 for b in base],
            label="without annexed options",
        )
        ax.set_xticks(x, [t if len(t) <= 24 else t[:22] + ".." for t in tasks], fontsize=7)
        ax.set_ylabel(ylabel, fontsize=8)
        ax.set_title(f"{name}: forward transfer", fontsize=9)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    files["transfer"] = str(out / "transfer.png")
    fig.savefig(files["transfer"], dpi=110)
    plt.close(fig)

    # 2. Success curves per task (mean over seeds; dashed: without annexed options).
    fig, axes = plt.subplots(1, len(tasks), figsize=(3.2 * len(tasks), 3.0), squeeze=False)
    for k, ax in enumerate(axes[0]):
        for key, style, label in (("curve", "-", "grown"), ("baseline", "--", "without annexed")):
            curves = []
            for res in doc["results"]:
                r = res["tasks"][k]
                c = r["curve"] if key == "curve" else (r.get("baseline") or {}).get("curve")
                if c:
                    curves.append(np.array(c, dtype=float))
            if curves:
                n = min(len(c) for c in curves)
                steps = curves[0][:n, 0]
                ys = np.stack([c[:n, 1] for c in curves])
                ax.plot(steps, ys.mean(0), style, label=label)
                ax.fill_between(steps, ys.min(0), ys.max(0), alpha=0.15)
        ax.axhline(0.9, color="grey", lw=0.6)
        ax.set_title(tasks[k] if len(tasks[k]) <= 30 else tasks[k][:28] + "..", fontsize=8)
        ax.set_xlabel("steps")
        ax.set_ylim(-0.02, 1.02)
        if k == 0:
            ax.set_ylabel("success rate")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    files["curves"] = str(out / "curves.png")
    fig.savefig(files["curves"], dpi=110)
    plt.close(fig)

    # 3. Library size and retention along the stream.
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(7.5, 3.0))
    a1.plot(x, [r["library_size"] or 0 for r in table], "o-")
    a1.yaxis.get_major_locator().set_params(integer=True)
    a1.set_xticks(x, tasks)
    a1.set_ylabel("options in library")
    a1.set_title("library size after each task", fontsize=9)
    a2.bar(x, [r["retention"] if r["retention"] is not None else 0 for r in table])
    a2.axhline(0.95, color="grey", lw=0.6)
    a2.set_xticks(x, tasks)
    a2.set_ylim(0, 1.1)
    a2.set_title("retention with the final library", fontsize=9)
    fig.tight_layout()
    files["library"] = str(out / "library.png")
    fig.savefig(files["library"], dpi=110)
    plt.close(fig)

    md = [
        f"# Stream {name}",
        "",
        f"Seeds: {doc['seeds']}; stream file `{doc['stream']['path']}`.",
        "",
    ]
    md += ["```", format_table(table, TABLE_COLUMNS), "```", ""]
    md += ["Annexation:", ""] + [f"- {line}" for line in annex_outcomes(doc)] + [""]
    md += [f"![{k}]({Path(v).name})" for k, v in files.items()]
    files["report"] = str(out / "report.md")
    Path(files["report"]).write_text("\n".join(md) + "\n")
    return {"table": table, "files": files, "annex": annex_outcomes(doc)}


def _seed_vals(doc: dict, k: int, key: str, *, baseline: bool = False) -> list[float]:
    vals = []
    for res in doc["results"]:
        r = res["tasks"][k]
        budget = doc["stream"]["tasks"][k]["steps"]
        if baseline:
            r = r.get("baseline")
            if not r:
                continue
        if key == "stays_0.9":  # from the stored curve
            vals.append(float(steps_to_stay(r.get("curve") or [], 0.9, budget)))
            continue
        v = r.get(key)
        vals.append(float(v if v is not None else budget))
    return vals
