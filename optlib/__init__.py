"""optlib's Python API: the loop's verbs, each returning the record the CLI prints as JSON.

>>> import optlib
>>> optlib.init("lib.db")["options_by_env"]                      # `optlib init --json`
>>> optlib.families()                                            # ['craftworld', 'kitchen', ...]
>>> optlib.fit_index("lib.db", "craftworld", tasks=200, epochs=2)  # `optlib index fit --json`
>>> optlib.retrieve("lib.db", "craftworld", "plank")              # `optlib retrieve --json`
>>> run = optlib.train("lib.db", "craftworld", "plank", options=["get_wood"], steps=20_000)
>>> optlib.annex("lib.db", run["seeds"][0]["run_id"])            # `optlib annex RUN --json`
>>> optlib.run_stream("demo-stream", out="runs/demo")            # `optlib stream --json`
>>> optlib.import_option("lib.db", "make_plank.optlib")           # `optlib import --json`

A library argument is a path or an open :class:`~optlib.library.OptionLibrary`
(:func:`open_library`). Bad input raises :class:`~optlib.core.errors.OptlibError` before
anything is written. Nothing heavy is imported here: ``import optlib.cli`` runs this module.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from contextlib import contextmanager
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import TYPE_CHECKING, Any

from optlib.core.isa import pin_isa

pin_isa()  # before numpy or torch loads: the same kernels, so the same results, on every x86 CPU

from optlib.retrieval.topp import TRAIN_TOP_P  # noqa: E402  (it loads numpy: after the pin)

if TYPE_CHECKING:
    from collections.abc import Iterator

    from optlib.library import OptionLibrary

try:
    __version__ = version("optlib")
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

__all__ = [
    "__version__",
    "annex",
    "check_export",
    "families",
    "fit_index",
    "import_option",
    "init",
    "open_library",
    "retrieve",
    "run_stream",
    "train",
]


def families() -> list[str]:
    """Every env family: the built-ins (craftworld, kitchen, and minigrid where its extra is
    installed), then the installed plugins (sorted)."""
    from optlib.envs.catalog import families as _families

    return _families()


def open_library(
    path: str | os.PathLike[str], *, create: bool = True, readonly: bool = False
) -> OptionLibrary:
    """The library at ``path`` (a context manager). ``create``: make it if missing and register
    every family's pre-encoded options, as ``optlib init`` (existing names are left alone)."""
    from optlib.core import args
    from optlib.envs.builtins import builtin_specs
    from optlib.library import OptionLibrary

    create, readonly = args.flag("create", create), args.flag("readonly", readonly)

    specs = builtin_specs() if create and not readonly else None  # a broken family: no file
    lib = OptionLibrary.open(path, readonly=readonly, create=create and not readonly)
    if specs is not None:
        try:
            register_builtins(lib, specs)
        except BaseException:
            lib.close()
            raise
    return lib


def register_builtins(lib: OptionLibrary, specs: list) -> int:
    """Register ``specs`` (``envs.builtins.builtin_specs``) in ``lib``; the number added. If
    they are refused (a name another family's option has) in a file this open created, the
    file goes too: a failed ``init`` leaves nothing behind."""
    from optlib.library import register_options

    try:
        return register_options(lib, specs)
    except BaseException:
        if lib.created and lib.path is not None:
            lib.close()
            for suffix in ("", "-wal", "-shm"):
                Path(f"{lib.path}{suffix}").unlink(missing_ok=True)
        raise


def init(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Create the library (if needed) and register the pre-encoded options: ``optlib init``."""
    from optlib.envs.builtins import builtin_specs
    from optlib.library import OptionLibrary

    specs = builtin_specs()  # first: a family that cannot list its options leaves no file
    with OptionLibrary.open(path, create=True, quick_check=True) as lib:
        return init_record(lib, register_builtins(lib, specs))


def init_record(lib: OptionLibrary, added: int) -> dict[str, Any]:
    """What ``optlib init --json`` prints about ``lib`` after ``added`` options were added."""
    counts = {e: len(lib.find(env=e)) for e in sorted({r.env for r in lib.find()})}
    return {
        "db": str(lib.path),
        "created": lib.created,
        "schema_version": lib.schema_version,
        "added": added,
        "options_by_env": counts,
    }


@contextmanager
def _opened(lib: Any, *, write: bool) -> Iterator[OptionLibrary]:
    """``lib`` as an open library: used as is if open, else opened (and closed) here."""
    from optlib.library import OptionLibrary

    if isinstance(lib, OptionLibrary):
        lib.conn  # noqa: B018 - a closed library fails here, before any work
        if write and lib.readonly:
            from optlib.library.errors import ReadOnlyError

            raise ReadOnlyError(f"library {lib.path} is open read-only; writes are not allowed")
        yield lib
        return
    with OptionLibrary.open(_path(lib), readonly=not write, create=False, quick_check=write) as o:
        yield o


def _path(lib: Any) -> str:
    from optlib.core.errors import InvalidInputError
    from optlib.library import OptionLibrary

    if isinstance(lib, OptionLibrary):
        return str(lib.path)
    if not isinstance(lib, (str, os.PathLike)):
        raise InvalidInputError(
            f"a library is a path or an OptionLibrary, not {type(lib).__name__}"
        )
    return os.fspath(lib)


def fit_index(
    lib: Any,
    env: str,
    *,
    tasks: int | None = None,
    epochs: int | None = None,
    seed: int = 0,
    dim: int = 64,
    eval_tasks: int | None = None,
) -> dict[str, Any]:
    """Train ``env``'s retrieval index over the library's options: ``optlib index fit``."""
    from optlib.core import args
    from optlib.core.limits import MAX_DIM, MAX_EPOCHS, MAX_INDEX_TASKS
    from optlib.retrieval.index import fit_index as _fit

    env = args.env("env", env)
    tasks = args.optional_count("tasks", tasks, 1, MAX_INDEX_TASKS)
    epochs = args.optional_count("epochs", epochs, 1, MAX_EPOCHS)
    eval_tasks = args.optional_count("eval_tasks", eval_tasks, 1, MAX_INDEX_TASKS)
    seed, dim = args.seed("seed", seed), args.count("dim", dim, 1, MAX_DIM)

    with _opened(lib, write=True) as o:
        return _fit(o, env, tasks=tasks, epochs=epochs, seed=seed, dim=dim, eval_tasks=eval_tasks)


def retrieve(
    lib: Any,
    env: str,
    task: str,
    *,
    seed: int = 0,
    top_p: float | None = None,
    top_k: int | None = None,
    threshold: float | None = None,
    dedupe: bool = True,
    exclude: Sequence[str] = (),
) -> dict[str, Any]:
    """The options the index retrieves for one instance of ``task``: ``optlib retrieve``
    (``{env, task, seed, retrieved: [{name, ref, version, prob, needed, role, success,
    members}]}``): one option per role, the most reliable one, unless ``dedupe`` is
    False; never one of ``exclude`` (names or refs). ``needed`` is an oracle column (the
    planner's shortest plan uses the option), shown for inspection; nothing that trains asks
    the planner this way."""
    from optlib.core import args
    from optlib.core.limits import MAX_LIBRARY_SIZE
    from optlib.retrieval.index import retrieve as _retrieve
    from optlib.retrieval.topp import selection

    env, task, seed = args.env("env", env), args.text("task", task), args.seed("seed", seed)
    top_p, threshold = args.fraction("top_p", top_p), args.fraction("threshold", threshold)
    top_k = args.optional_count("top_k", top_k, 1, MAX_LIBRARY_SIZE)
    dedupe, exclude = args.flag("dedupe", dedupe), args.names("exclude", exclude)
    selection(top_p=top_p, top_k=top_k, threshold=threshold)  # a bad p fails before the open
    with _opened(lib, write=False) as o:
        # an unknown option, or another family's, is an error, not silently nothing excluded;
        # a ref through an alias (get_wood@latest) excludes the version it names
        resolved = []
        for ref in exclude:
            rec = o.get(ref).of_env(env, "exclude:")
            resolved.append(rec.ref if "@" in ref else ref)
        got = _retrieve(
            o,
            env,
            task,
            seed=seed,
            top_p=top_p,
            top_k=top_k,
            threshold=threshold,
            dedupe=dedupe,
            exclude=resolved,
            needed=True,  # ORACLE column of an inspection call: the planner's shortest plan
        )
    return {"env": env, "task": task, "seed": seed, "retrieved": [r.to_dict() for r in got]}


def train(
    lib: Any,
    env: str,
    task: str,
    *,
    options: Sequence[str] | None = None,
    retrieve: bool = False,
    top_p: float = TRAIN_TOP_P,
    base: bool = True,
    mode: str = "teleport",
    base_reward: str = "shaping",
    offpolicy: bool = False,
    relocate: bool = False,
    steps: int | None = None,
    seeds: int = 1,
    seed_start: int = 0,
    workers: int | None = None,
    executor: str = "process",
    out: str | os.PathLike[str] | None = None,
    resume: bool = False,
    preset: str = "default",
    overrides: dict[str, Any] | None = None,
    store: bool = True,
) -> dict[str, Any]:
    """Train the augmented agent over ``options`` (+ the base network) on ``task``, one run per
    seed, stored in the library unless ``store=False``: ``optlib train``. Returns the seeds'
    figures (``seeds: [{seed, run_id, final_mean_reward, steps_to_90pct, ...}]``), the config
    and the curve's PNG (written when ``out`` is given). ``lib`` may be None without ``store``,
    ``retrieve`` or learned options."""
    from optlib.adaptation.config import canonical, dotted_name, for_env, validate_for_env
    from optlib.adaptation.config import preset as preset_overrides
    from optlib.adaptation.runner import plot_curves, run_seeds, store_results, summarize
    from optlib.adaptation.trainer import make_options
    from optlib.core import args
    from optlib.core.errors import InvalidInputError, NotFoundError
    from optlib.core.limits import MAX_SEED, MAX_SEEDS, MAX_STEPS, MAX_WORKERS
    from optlib.envs.catalog import family
    from optlib.retrieval.topp import selection

    env, task = args.env("env", env), args.text("task", task)
    options = None if options is None else args.names("options", options)
    retrieve, base = args.flag("retrieve", retrieve), args.flag("base", base)
    offpolicy, relocate = args.flag("offpolicy", offpolicy), args.flag("relocate", relocate)
    resume, store = args.flag("resume", resume), args.flag("store", store)
    top_p = args.fraction("top_p", top_p)
    selection(top_p=top_p)  # the retrieval rule's range, whether or not it retrieves
    steps = args.optional_count("steps", steps, 1, MAX_STEPS)
    seeds = args.count("seeds", seeds, 1, MAX_SEEDS)
    seed_start = args.seed("seed_start", seed_start)
    workers = args.optional_count("workers", workers, 1, MAX_WORKERS)
    out = args.path("out", out)
    if out is not None and Path(out).exists() and not Path(out).is_dir():
        raise InvalidInputError(f"out {out} is a file, not a folder")
    if overrides is not None and not isinstance(overrides, dict):
        raise InvalidInputError(f"overrides must be a dict of field: value, got {overrides!r}")
    if seeds < 1 or seed_start < 0 or seed_start + seeds - 1 > MAX_SEED:
        raise InvalidInputError(
            f"seeds must lie in [0, {MAX_SEED}] (seed_start + seeds - 1; --seed-start, --seeds)"
        )
    if resume and out is None:
        raise InvalidInputError("resume needs out, where the checkpoints are (--resume, --out)")
    if options is not None and retrieve:
        raise InvalidInputError("give options or retrieve, not both (--options, --retrieve)")
    api = family(env)
    shipped = set(api.option_names())
    path = _path(lib) if lib is not None else None
    retrieved: list[dict[str, Any]] = []
    if retrieve:
        if path is None:
            raise InvalidInputError("retrieve=True needs a library")
        from optlib.core.seeding import world_seed
        from optlib.retrieval.index import retrieve as retrieve_options
        from optlib.retrieval.index import runnable_refs

        with _opened(lib, write=False) as o:  # read-only: a missing library has no index
            # the first seed's first training world (what streams query, too)
            world = world_seed(seed_start, "train", 0)
            got = retrieve_options(o, env, task, seed=world, top_p=top_p)
            # shipped options by name; learned ones by their library ref (loaded in the workers)
            names = runnable_refs(o, got)
        retrieved = [{"name": o.name, "ref": o.ref, "prob": float(o.prob)} for o in got]
    else:
        names = list(options or [])
    learned = [n for n in names if n not in shipped]
    kw: dict[str, Any] = dict(
        task=task,
        options=names,
        library=path if (retrieve or learned) else None,
        base=base,
        mode=mode,
        base_reward=base_reward,
        offpolicy=offpolicy,
        relocate_after_option=relocate,
    )
    if steps is not None:
        kw["total_steps"] = steps
    kw.update(preset_overrides(preset, env))
    for key in overrides or {}:
        name = dotted_name(key)
        if name is None:
            raise InvalidInputError(f"override {key!r}: no such config field")
        if name in ("env", "task", "options", "run.seed"):
            raise InvalidInputError(f"override {key!r}: pass it as train's own argument")
    kw.update(canonical(overrides or {}))
    config = for_env(env, **kw)
    validate_for_env(config)  # a bad task, gamma or option fails now, not in a worker process
    if config.run.library is not None:  # learned options are read from it: it must exist already
        if path is None or not Path(config.run.library).exists():
            raise NotFoundError(
                f"unknown option(s) {', '.join(learned)}: not a {config.env} option, and "
                + ("no library was given" if path is None else f"library {path} does not exist")
            )
        with _opened(lib, write=False):
            pass
    make_options(api, names, config.run.library)
    if store:  # a library that cannot take the runs fails now, not after training
        if path is None:
            raise InvalidInputError("store=True needs a library")
        with _opened(lib, write=True):
            pass
    seed_list = list(range(seed_start, seed_start + seeds))
    n_workers = workers if workers is not None else min(seeds, os.cpu_count() or 1)
    # a stored run with a base network records its agent's own episodes: what annex reads
    exp = config.run.eval_episodes if store and base else 0
    results = run_seeds(config, seed_list, workers=n_workers, executor=executor, out_dir=out,
                        resume=resume, experience=exp)  # fmt: skip
    run_ids = store_results(path, results) if store else []
    summary = summarize(results)
    png = None
    if out is not None:
        label = f"{task} [{','.join(names)}]" + (" + base" if base else "")
        png = str(plot_curves({label: results}, Path(out) / "curve.png", title=label))
    for row, rid in zip(summary["seeds"], run_ids or [None] * len(results), strict=True):
        row["run_id"] = rid
    payload = {
        "env": config.env,
        "task": task,
        "options": names,
        "base": base,
        "steps": config.run.total_steps,
        "preset": preset,
        "config": _without_seed(config.to_dict()),
        **summary,
        "curve_png": png,
    }
    if retrieved:
        payload["retrieved"] = retrieved
    return payload


def _without_seed(config: dict[str, Any]) -> dict[str, Any]:
    """A run's saved config less its seed (the payload's config is every seed's)."""
    return {**config, "run": {k: v for k, v in config["run"].items() if k != "seed"}}


def annex(
    lib: Any,
    run_id: int,
    *,
    name: str | None = None,
    abstraction: str = "none",
    force: bool = False,
    worlds: int = 30,
    seed: int = 0,
    greedy: bool = False,
) -> dict[str, Any]:
    """Package training run ``run_id``'s base network as new neural option(s), evaluate them,
    refuse near-duplicates (unless ``force``: a new version of the option it repeats), add them
    and fit their keys, in one transaction: ``optlib annex``."""
    from optlib.annexation.annex import AnnexSettings
    from optlib.annexation.annex import annex as _annex
    from optlib.core import args
    from optlib.core.limits import MAX_RUN_ID, MAX_WORLDS
    from optlib.library.store import check_name

    run_id = args.count("run_id", run_id, 1, MAX_RUN_ID)
    abstraction, force = args.text("abstraction", abstraction), args.flag("force", force)
    worlds = args.count("worlds", worlds, 1, MAX_WORLDS)
    seed, greedy = args.seed("seed", seed), args.flag("greedy", greedy)
    if name is not None:
        check_name(name)  # a bad name fails before the evaluation, not at the final write
    settings = AnnexSettings(eval_worlds=worlds, seed=seed, greedy=greedy)
    with _opened(lib, write=True) as o:
        return _annex(o, run_id, name=name, abstraction=abstraction, force=force, settings=settings)


def run_stream(
    stream: str | os.PathLike[str],
    *,
    lib: Any = None,
    seeds: int = 1,
    out: str | os.PathLike[str] | None = None,
    workers: int = 1,
    quiet: bool = True,
    seed_start: int = 0,
    resume: bool = False,
) -> dict[str, Any]:
    """Run a task stream (a stream file, or a shipped one's name): retrieve, train, evaluate,
    annex, next, for seeds ``seed_start ..``; ``lib`` is the first seed's library (grown;
    default the stream's own OUT/seed-<s>.db). A seed that raises does not stop the others:
    what finished is written, then :class:`~optlib.core.errors.RunFailed` names the failures;
    ``resume`` runs only the seeds that OUT holds no finished result of.
    Returns ``{summary, files, results}``, as ``optlib stream --json``."""
    from optlib.core import args
    from optlib.core.errors import InvalidInputError
    from optlib.core.limits import MAX_SEEDS, MAX_WORKERS
    from optlib.streams import load_stream
    from optlib.streams import run_stream as _run_stream

    if not isinstance(stream, str | os.PathLike):
        raise InvalidInputError(f"stream must be a stream file or a shipped name, got {stream!r}")
    seeds, workers = (
        args.count("seeds", seeds, 1, MAX_SEEDS),
        args.count("workers", workers, 1, MAX_WORKERS),
    )
    seed_start, out = args.seed("seed_start", seed_start), args.path("out", out)
    quiet, resume = args.flag("quiet", quiet), args.flag("resume", resume)
    load_stream(stream)  # a bad stream file is named first, before its library
    path = _path(lib) if lib is not None else None
    if path is not None:
        with _opened(path, write=True):  # it must exist and be sound (only init makes one)
            pass
    doc = _run_stream(
        stream,
        db=path,
        seeds=seeds,
        out=out,
        quiet=quiet,
        workers=workers,
        seed_start=seed_start,
        resume=resume,
    )
    return {"summary": doc["summary"], "files": doc["report"]["files"], "results": doc["results"]}


def check_export(file: str | os.PathLike[str]) -> dict[str, Any]:
    """Verify an export file as ``optlib import`` does, with no library: its checksums and form
    (``library.transfer``), what the env layer knows of its abstraction and conditions
    (``envs.records``) and, for a neural option, the metadata a load reads
    (``adaptation.option_metadata``). Returns its option record; a bad file raises an
    :class:`~optlib.core.errors.OptlibError` naming the first problem."""
    from optlib.adaptation.option_metadata import check_record_metadata
    from optlib.core import args
    from optlib.core.errors import InvalidInputError
    from optlib.envs.records import check_env_fields
    from optlib.library.transfer import read_export

    path = args.path("file", file)
    if path is None:
        raise InvalidInputError("file must be a path to an export file, not None")
    option = read_export(path)["option"]
    check_env_fields(option, path)
    check_record_metadata(option)
    return option


def import_option(lib: Any, file: str | os.PathLike[str]) -> dict[str, Any]:
    """Add the option of an export file as a new version (its own number if newer than every
    version here): ``optlib import``. The file is checked first (:func:`check_export`), before
    the library is opened for writing; returns the new record."""
    check_export(file)
    with _opened(lib, write=True) as o:
        return o.import_(os.fspath(file)).to_dict()
