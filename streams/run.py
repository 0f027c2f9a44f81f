"""Running a stream: per seed, each task is retrieved, trained, compared with its baseline and annexed.

Where each seed's library lives, and the checks made before any is touched:
:mod:`optlib.streams.libraries`.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from optlib.adaptation.neural_option import load_option
from optlib.adaptation.runner import map_in_processes
from optlib.annexation.annex import AnnexSettings, annex
from optlib.annexation.errors import AnnexError
from optlib.annexation.key import refit_keys
from optlib.annexation.segments import SplitError
from optlib.core import limits
from optlib.core.errors import InvalidInputError, RunFailed
from optlib.core.jsonable import to_jsonable
from optlib.core.progress import progress
from optlib.streams.libraries import (
    _check_explicit_options,
    _fresh_stream_library,
    _library_paths,
    end_stream_run,
    set_stream_status,
)
from optlib.streams.report import write_report
from optlib.streams.retrieve import ensure_index, prepare_library, retrieve_options
from optlib.streams.spec import StreamSpec, TaskSpec, load_stream, task_config
from optlib.streams.summary import steps_to_success, success_curve, summarise, transfer


def _train(lib: Any, env: str, spec: TaskSpec, names: list[str], seed: int, refs: dict[str, str]):
    from optlib.annexation.training import train_with_options

    # by name the latest version; ``refs``: the version retrieval chose where it is another
    opts = {n: load_option(lib, refs.get(n, n), seed=seed) for n in names}
    cfg = task_config(env, spec, names, seed)
    trainer, result = train_with_options(cfg, opts)
    return trainer, result


def _imitation_run(lib: Any, env: str, spec: TaskSpec, names: list[str], seed: int) -> int:
    from optlib.annexation.imitation import add_imitation_run

    return add_imitation_run(lib, env=env, task=spec.task, had=names, seed=seed)


def _store_run(
    lib: Any,
    env: str,
    task: str,
    result: Any,
    seed: int,
    kind: str = "train",
    experience: Any = None,
) -> int:
    artifacts = dict(result.artifacts)
    if experience is not None:
        from optlib.adaptation.experience import ARTIFACT

        artifacts[ARTIFACT] = experience.to_arrays()
    return lib.add_run(
        kind=kind,
        env=env,
        task=task,
        config=result.config,
        metrics=to_jsonable({**result.metrics, "curve": result.curve}),  # NaN: None
        seed=seed,
        artifacts=artifacts,
    )


class _Unavailable:
    """A slot of a trained agent whose option the final library no longer retrieves: it never
    starts (choosing it fails, as an option that is not there), so retention can fail."""

    teleportable = True
    max_steps = 1

    def __init__(self, name: str) -> None:
        self.name = name

    def can_start(self, state: Any) -> bool:
        return False

    def available(self, state: Any) -> bool:
        return False

    def policy(self, state: Any) -> int:
        return 0

    def should_stop(self, state: Any) -> bool:
        return True

    def action_probs(self, state: Any, n_actions: int) -> np.ndarray:
        p = np.zeros(n_actions, dtype=np.float32)
        p[0] = 1.0
        return p


def _used(choice_counts: dict[str, int], threshold: float = 0.01) -> list[str]:
    total = sum(choice_counts.values()) or 1
    return [k for k, v in choice_counts.items() if v / total >= threshold]


def grown(annexed: Sequence[str], landed: Sequence[str]) -> list[str]:
    """The stream's annexed names after an annex landed ``landed``: each name once, in order
    (two subtasks of one run can land as versions of one name; a task is offered a name once)."""
    return list(dict.fromkeys([*annexed, *landed]))


def run_seed(
    spec: StreamSpec, seed: int, lib_path: Path, out: Path, *, quiet: bool = True
) -> dict[str, Any]:
    """One seed of the stream on the library at ``lib_path``; returns its per-task rows.

    A seed runs on one thread (numpy's BLAS and torch, :mod:`optlib.core.threads`): seeds run
    as processes, and so a seed's result does not depend on the machine's cores or load.
    """
    from optlib.core.threads import single_threaded

    with single_threaded():
        try:
            return _run_seed(spec, seed, lib_path, out, quiet=quiet)
        except BaseException as exc:  # the stream's run row says how it ended, not "running"
            killed = isinstance(exc, KeyboardInterrupt | SystemExit)
            end_stream_run(spec.name, lib_path, "killed" if killed else "failed")
            raise


def _run_seed(
    spec: StreamSpec, seed: int, lib_path: Path, out: Path, *, quiet: bool = True
) -> dict[str, Any]:
    from optlib.library.store import OptionLibrary

    rows: list[dict[str, Any]] = []
    annexed: list[str] = []
    label_runs: list[int] = []  # the runs of the tasks run so far (the keys' labels)
    trainers = []
    with OptionLibrary.open(lib_path) as lib:
        prepare_library(lib, spec.env, spec.remove)
        index_info = None
        if spec.uses_index():
            index_info = ensure_index(lib, spec.env, spec.index, seed, spec.remove)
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
                from optlib.adaptation.experience import record_experience

                trainer, result = _train(lib, spec.env, t, names, seed, rinfo.get("refs", {}))
                # the agent's own episodes: what annexation learns the new option from
                # (and where it used annexed options: their keys are refitted from it)
                keep = t.annex or (t.refit_keys and any(a in names for a in annexed))
                exp = record_experience(trainer, t.eval_episodes) if keep else None
                run_id = _store_run(lib, spec.env, t.task, result, seed, experience=exp)
                m = result.metrics
            label_runs.append(run_id)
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
                    _, bres = _train(lib, spec.env, t, base_names, seed, rinfo.get("refs", {}))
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
                tr = transfer([row["steps_to_0.9"]], [row["baseline"]["steps_to_0.9"]], t.steps)
                # a bound where an arm never got there ("<=": the baseline did not)
                row["transfer_ratio"] = tr["ratio"] if tr else None
                row["transfer_bound"] = tr["bound"] if tr else None
            # OI-HRL's key labels over the tasks so far: where the offered annexed options
            # appeared in this task's successful episodes, or did not.
            if t.refit_keys and t.learner == "rl" and row["annexed_offered"]:
                row["key_refits"] = refit_keys(
                    lib, spec.env, row["annexed_offered"], label_runs, seed=seed, top_p=t.top_p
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
                        label_runs=list(label_runs),
                        skip_duplicates=t.duplicates == "skip",
                    )
                    row["annex"] = {
                        "status": "annexed",
                        "options": [_annex_row(o) for o in rep["options"]],
                        "left_out": list(rep.get("skipped", [])),
                    }
                    annexed = grown(annexed, [o["name"] for o in rep["options"]])
                except (AnnexError, SplitError) as exc:
                    row["annex"] = {"status": "refused", "reason": str(exc)}
            elif not t.annex:
                row["annex"] = {"status": "skipped", "reason": "annex = false"}
            else:
                row["annex"] = {"status": "skipped", "reason": "the base network was not used"}
            # what the stream's library offers: seed 0's may still hold the removed options
            row["library_size"] = sum(o.name not in spec.remove for o in lib.find(env=spec.env))
            row["seconds"] = time.perf_counter() - t0
            rows.append(row)
            if not quiet:
                _echo_row(row)
        # Retention: every task solved again with the final library - its options retrieved
        # again (options added later can change what retrieval returns), the annexed ones
        # offered; an option of the agent that is not retrieved now is not there for it.
        for (t, trainer, names), row in zip(trainers, rows, strict=True):
            if trainer is None:  # an imitation task has no agent to evaluate again
                row["final_library_success"] = row["retention"] = None
                continue
            row.update(retention_row(lib, spec, t, trainer, names, row, annexed, seed))
        set_stream_status(lib, spec.name, "finished", {"tasks": len(rows)})
    return {"seed": seed, "library": str(lib_path), "index": index_info, "tasks": rows}


def retention_row(
    lib: Any,
    spec: StreamSpec,
    t: TaskSpec,
    trainer: Any,
    names: list[str],
    row: dict[str, Any],
    annexed: Sequence[str],
    seed: int,
) -> dict[str, Any]:
    """Solve task ``t`` again with the final library: re-retrieve, evaluate the trained agent.

    Each of the agent's option slots gets the final library's version of its name that is
    retrieved (or offered as annexed, the latest) now, else an option that never starts.
    Returns ``final_library_success``, ``retention`` (over the task's own evaluation success)
    and ``retrieval_final`` (what was retrieved then and now, what the agent lost, what it
    gained but has no slot for).
    """
    retrieved, rinfo = retrieve_options(lib, spec.env, t, seed, spec.remove)
    now, refs = list(dict.fromkeys([*retrieved, *annexed])), rinfo.get("refs", {})
    slots = [
        load_option(lib, refs.get(n, n), seed=seed) if n in now else _Unavailable(n) for n in names
    ]
    trainer.options = slots
    ev, _ = trainer.evaluate(t.eval_episodes)
    own = row["eval_success"]
    final = ev["eval_success_rate"]
    offered_only = set(row.get("annexed_offered", [])) - set(row.get("annexed_retrieved", []))
    before = [n for n in names if n not in offered_only]
    return {
        "final_library_success": final,
        "retention": final / own if own and np.isfinite(own) and own > 0 else None,
        "retrieval_final": {
            "retrieved_before": before,
            "retrieved_now": retrieved,
            "lost": [n for n in names if n not in now],
            "new_unused": [n for n in retrieved if n not in names],
        },
    }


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
    max_steps: int | None = None,
    seed_start: int = 0,
    resume: bool = False,
) -> dict[str, Any]:
    """Run the stream file at ``path`` for ``seeds`` seeds; write ``OUT/stream.json`` + report.

    Each finished seed is also kept as ``OUT/seed-<s>.json``. A seed that raises does not stop
    the others: ``stream.json`` and the report are written from the finished ones, with the
    failures listed (``failed``), and then :class:`RunFailed` names them. ``resume`` keeps the
    seeds whose ``OUT/seed-<s>.json`` this same stream (file contents and ``max_steps``) wrote,
    with their libraries, and runs the others again on fresh ones.

    ``workers > 1`` runs the seeds in that many processes (the results do not depend on it).
    ``max_steps`` caps every task's budget (a quick look at the loop, not its figures).
    ``seed_start``: the seeds are ``seed_start .. seed_start + seeds - 1`` (tuning runs use
    seeds 100 and up; reported figures seeds 0-4).

    The first seed grows the library at ``db`` (created if missing, never replaced; default
    ``OUT/seed-<s>.db``), every other seed ``s`` a fresh ``OUT/seed-<s>.db``. A rerun replaces those
    ``OUT`` libraries only if this stream created them; any other file there is refused.
    Everything is validated before the first library is touched. Returns the stream's results
    with the summary that :func:`summarise` computes (also printed by ``optlib stream``).
    """
    spec = load_stream(path)
    if max_steps is not None:  # a quick look: every task's budget capped (recorded in stream.json)
        if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
            raise InvalidInputError(f"max_steps must be a positive integer, got {max_steps!r}")
        spec.tasks = [dataclasses.replace(t, steps=min(t.steps, max_steps)) for t in spec.tasks]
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
    if isinstance(seed_start, bool) or not isinstance(seed_start, int) or seed_start < 0:
        raise InvalidInputError(f"--seed-start must be an integer >= 0, got {seed_start!r}")
    if seed_start + seeds - 1 > limits.MAX_SEED:
        raise InvalidInputError(f"--seed-start + --seeds - 1 must be <= {limits.MAX_SEED}")
    out_dir = Path(out) if out is not None else Path("runs") / "stream" / spec.name
    if out_dir.exists() and not out_dir.is_dir():
        raise InvalidInputError(f"output folder {out_dir} is a file")
    seed_list = list(range(seed_start, seed_start + seeds))
    lib_paths, owned = _library_paths(spec, db, seed_list, out_dir)
    _check_explicit_options(spec, db if seeds == 1 else None)
    done = _finished_seeds(spec, seed_list, lib_paths, out_dir) if resume else {}
    if resume and 0 not in owned and seed_list[0] not in done:
        raise InvalidInputError(
            f"--resume: seed {seed_list[0]} has no finished result in {out_dir}, and its library "
            f"{db} (not the stream's own) may hold what its run had grown: rerun without --resume"
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    for k in owned:
        if seed_list[k] not in done:
            _fresh_stream_library(spec, seed_list[k], lib_paths[k])
    jobs = [(s, p) for s, p in zip(seed_list, lib_paths, strict=True) if s not in done]
    t0 = time.perf_counter()
    if int(workers) == 1 or len(jobs) <= 1:
        outcomes = [
            _run_seed_kept(spec, s, path, out_dir, quiet)
            for s, path in progress(jobs, desc=f"stream {spec.name}")
        ]
    else:
        # Seeds are independent (each has its own library file): one process per seed.
        outcomes = map_in_processes(
            _run_seed_kept,
            [(spec, s, path, out_dir, True) for s, path in jobs],
            workers=int(workers),
            desc=f"stream {spec.name}",
        )
    failed = [o for o in outcomes if "failed" in o]
    got = {o["seed"]: o for o in outcomes if "failed" not in o} | done
    results = [got[s] for s in seed_list if s in got]
    doc: dict[str, Any] = {
        "stream": spec.to_dict(),
        "seeds": len(results),
        "seed_start": int(seed_start),
        "seconds": time.perf_counter() - t0,
        "results": results,
    }
    if resume:
        doc["resumed_seeds"] = sorted(done)
    if failed:
        doc["failed"] = failed
    if results:
        doc["summary"] = summarise(doc)
        (out_dir / "stream.json").write_text(json.dumps(to_jsonable(doc), indent=1))
        doc["report"] = write_report(out_dir)
    if failed:
        what = "; ".join(f"seed {o['seed']}: {o['failed']}" for o in failed)
        kept = f"the {len(results)} finished in {out_dir / 'stream.json'}, " if results else ""
        # --resume refuses a failed seed that grew --db (not the stream's own library)
        again = "--resume runs only the failed ones again"
        if 0 not in owned and any(o["seed"] == seed_list[0] for o in failed):
            again = f"run it again without --resume ({db} keeps what the failed run added)"
        err = RunFailed(f"stream {spec.name}: {len(failed)} seed(s) failed ({what}); {kept}{again}")
        err.doc = doc  # type: ignore[attr-defined] - what finished, for --json
        raise err
    return doc


def _seed_file(out_dir: Path, seed: int) -> Path:
    return out_dir / f"seed-{seed}.json"


def _stream_key(spec: StreamSpec) -> dict[str, Any]:
    """What a kept seed must have run: the stream as parsed, wherever its file was read from."""
    return {k: v for k, v in spec.to_dict().items() if k != "path"}


def _run_seed_kept(
    spec: StreamSpec, seed: int, lib_path: Path, out_dir: Path, quiet: bool = True
) -> dict[str, Any]:
    """One seed, kept as ``OUT/seed-<s>.json`` once it finished; a seed that raises returns
    ``{"seed", "failed": "<type>: <message>"}`` so that the others go on."""
    try:
        res = run_seed(spec, seed, lib_path, out_dir, quiet=quiet)
    except Exception as exc:  # noqa: BLE001 - reported per seed; the stream raises after all
        return {"seed": seed, "library": str(lib_path), "failed": f"{type(exc).__name__}: {exc}"}
    f = _seed_file(out_dir, seed)
    tmp = f.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(to_jsonable({"stream": _stream_key(spec), "result": res})))
    tmp.replace(f)  # a kill mid-write leaves no half a result
    return res


def _same(a: Any, b: Any) -> bool:
    """Equal as JSON (a kept file's lists against a spec's tuples)."""
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def _finished_seeds(
    spec: StreamSpec, seeds: list[int], lib_paths: list[Path], out_dir: Path
) -> dict[int, dict[str, Any]]:
    """The seeds whose kept result this same stream wrote, with their library still there."""
    done = {}
    for s, lib in zip(seeds, lib_paths, strict=True):
        f = _seed_file(out_dir, s)
        if not (f.is_file() and lib.is_file()):
            continue
        try:
            kept = json.loads(f.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            continue  # not a result this stream finished writing
        if not (isinstance(kept, dict) and isinstance(kept.get("result"), dict)):
            continue  # JSON, but not what _run_seed_kept writes: run the seed again
        if _same(kept.get("stream"), _stream_key(spec)):
            done[s] = kept["result"]
    return done
