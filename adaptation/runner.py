"""Several seeds in parallel worker processes (or on Ray), stored in the library, plotted."""

from __future__ import annotations

import math
import os
import signal
import textwrap
import threading
import time
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from optlib.adaptation.config import AgentConfig
from optlib.adaptation.trainer import TrainResult, train
from optlib.core.errors import InvalidInputError
from optlib.core.jsonable import to_jsonable
from optlib.core.limits import MAX_WORKERS
from optlib.core.metrics import MIN_EPISODES
from optlib.core.progress import progress

EXECUTORS = ("process", "ray")


def _train_worker(
    config: dict[str, Any],
    out_dir: str | None,
    resume: bool,
    experience: int = 0,
    quiet: bool = False,
    then: Callable[[TrainResult, str | None], None] | None = None,
) -> TrainResult:
    # One torch thread per worker: seeds run side by side instead (2-core machines).
    import torch

    if quiet:  # parallel workers draw no bars of their own (they would fight over stderr)
        os.environ["OPTLIB_QUIET"] = "1"

    torch.set_num_threads(1)
    result = train(AgentConfig.from_dict(config), out_dir, resume=resume, experience=experience)
    if then is not None:
        then(result, out_dir)
    return result


def seed_dir(out_dir: str | Path | None, seed: int) -> str | None:
    return None if out_dir is None else str(Path(out_dir) / f"seed{seed}")


def has_checkpoint(folder: str | None) -> bool:
    """Whether a seed's folder holds a checkpoint (an old pickled one too: resume refuses it)."""
    from optlib.adaptation.checkpoint import CHECKPOINT, LEGACY_CHECKPOINT

    return folder is not None and any(
        (Path(folder) / f).exists() for f in (CHECKPOINT, LEGACY_CHECKPOINT)
    )


def run_seeds(
    config: AgentConfig,
    seeds: Sequence[int],
    *,
    workers: int = 1,
    executor: str = "process",
    out_dir: str | Path | None = None,
    resume: bool = False,
    experience: int = 0,
) -> list[TrainResult]:
    """Train ``config`` once per seed; results in seed order (each with ``experience`` of its
    agent's own episodes recorded, :func:`~optlib.adaptation.trainer.train`).

    ``workers > 1`` runs seeds in parallel processes (``executor="process"``) - or
    ``executor="ray"`` hands them to a Ray cluster (``ray.init()``: a local one unless
    ``RAY_ADDRESS`` names another). ``resume`` continues each seed's checkpoint in
    ``out_dir``; where no seed has one it is refused rather than silently started afresh (a
    seed without one beside seeds with one starts afresh: it stopped before its first).
    """
    jobs = [(config.replace(seed=int(s)), seed_dir(out_dir, s)) for s in seeds]
    if resume and out_dir is not None and not any(has_checkpoint(d) for _, d in jobs):
        which = f"seed {seeds[0]}" if len(seeds) == 1 else f"seeds {seeds[0]}-{seeds[-1]}"
        raise InvalidInputError(
            f"nothing to resume in {out_dir}: no checkpoint of {which} there (drop --resume "
            "to start)"
        )
    done = [d for _, d in jobs if has_checkpoint(d)]
    if done and not resume:  # starting afresh would overwrite that run's checkpoint and curves
        raise InvalidInputError(
            f"{done[0]} holds a run's checkpoint: --resume (resume=True) goes on from it; give "
            "another --out to start afresh"
        )
    return run_jobs(
        jobs,
        workers=workers,
        executor=executor,
        resume=resume,
        desc=config.task,
        experience=experience,
    )


def run_jobs(
    jobs: Sequence[tuple[AgentConfig, str | Path | None]],
    *,
    workers: int = 1,
    executor: str = "process",
    resume: bool = False,
    desc: str = "runs",
    then: Callable[[TrainResult, str | None], None] | None = None,
    experience: int = 0,
) -> list[TrainResult]:
    """Train every ``(config, out_dir)`` job, ``workers`` at a time in one pool; results in order.

    One pool for all jobs keeps every worker busy (e.g. 8 settings x 3 seeds on 2 cores).
    ``then(result, out_dir)``, a module-level function (the workers are spawned processes),
    runs in the worker after each job's training: post-processing that then shares the pool
    with the runs still training instead of waiting for the last of them (processes only).
    """
    if executor not in EXECUTORS:
        raise InvalidInputError(f"unknown executor {executor!r} (one of {', '.join(EXECUTORS)})")
    if isinstance(workers, bool) or not isinstance(workers, int):
        raise InvalidInputError(f"workers must be an integer, got {workers!r}")
    if not 1 <= workers <= MAX_WORKERS:
        raise InvalidInputError(f"workers must be in [1, {MAX_WORKERS}], got {workers}")
    if not jobs:  # nothing to run (a pool of min(workers, 0) processes cannot be made)
        return []
    args = [(cfg.to_dict(), None if d is None else str(d), resume, experience) for cfg, d in jobs]
    if executor == "ray":
        if then is not None:
            raise InvalidInputError("post-processing in the workers (then) needs processes")
        return _run_ray(args)
    if workers == 1 or len(args) == 1:
        return [_train_worker(*a, False, then) for a in args]
    return map_in_processes(
        _train_worker, [(*a, True, then) for a in args], workers=workers, desc=f"{desc}: runs"
    )


def map_in_processes(
    fn: Callable[..., Any], calls: Sequence[tuple], *, workers: int, desc: str = "jobs"
) -> list[Any]:
    """``[fn(*c) for c in calls]``, ``workers`` processes at a time (spawned: no state shared
    with this process); results in the order of ``calls``, with one progress bar."""
    import multiprocessing as mp

    pool = ProcessPoolExecutor(
        max_workers=max(1, min(workers, len(calls))),
        mp_context=mp.get_context("spawn"),
        initializer=_exit_with_parent,
        initargs=(os.getpid(),),
    )
    try:
        futures = [pool.submit(fn, *c) for c in calls]
        bar = progress(total=len(futures), desc=desc)
        results = []
        for f in futures:  # in order, so the results do not depend on the worker count
            results.append(f.result())
            bar.update(1)
        bar.close()
    except (KeyboardInterrupt, SystemExit):
        # Ctrl-C to this process alone (``kill -INT``): stop the workers now; the pool's own
        # exit waits for every running job to end, for hours
        _stop_workers(pool)
        raise
    finally:
        pool.shutdown()  # a job that failed: the others still end (their checkpoints resume)
    return results


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    procs = list((getattr(pool, "_processes", None) or {}).values())  # no public handle (< 3.14)
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:  # as a terminal's Ctrl-C would: each job ends by its own KeyboardInterrupt
        if p.is_alive() and p.pid is not None:
            os.kill(p.pid, signal.SIGINT)
    end = time.monotonic() + 10
    for p in procs:
        p.join(timeout=max(0.0, end - time.monotonic()))
        if p.is_alive():
            p.terminate()
            p.join(timeout=5)


def _exit_with_parent(parent: int) -> None:
    """Pool worker start-up: exit once ``parent`` is gone. A parent killed by SIGTERM (``kill``,
    a scheduler; Ctrl-C reaches the whole group) leaves its workers training on, into the same
    run folders that a rerun or ``--resume`` then writes too."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _run_ray(jobs: list[tuple[dict[str, Any], str | None, bool, int]]) -> list[TrainResult]:
    # optlib sends nothing anywhere: no usage report unless the user asked Ray for one
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    try:
        import ray
    except ImportError as exc:
        raise InvalidInputError(
            "--executor ray needs the 'ray' package (pip install 'optlib[ray]')"
        ) from exc
    if not ray.is_initialized():  # else the caller's cluster (a test's, a notebook's)
        ray.init(include_dashboard=False, log_to_driver=False)
    remote = ray.remote(num_cpus=1)(_train_worker)
    return list(ray.get([remote.remote(*job) for job in jobs]))


def store_results(db: str | Path, results: Sequence[TrainResult], kind: str = "train") -> list[int]:
    """Record each seed's run (config, metrics, curve, base network weights, segments)."""
    from optlib.library import OptionLibrary

    ids = []
    with OptionLibrary.open(db) as lib:
        for res in results:
            cfg = res.config
            arts = dict(res.artifacts)
            # the curve's rows that have a finished episode in their window (no NaN stored)
            rows = [r for r in res.curve if np.isfinite(r.get("mean_reward", np.nan))]
            if rows:
                arts["curve"] = {
                    k: np.array([row[k] for row in rows], dtype=np.float64)
                    for k in ("step", "mean_reward", "success_rate")
                }
            ids.append(
                lib.add_run(
                    kind=kind,
                    env=cfg["env"],
                    task=cfg["task"],
                    config=cfg,
                    metrics=to_jsonable(res.metrics),
                    seed=int(cfg["run"]["seed"]),
                    status="finished",
                    artifacts=arts,
                )
            )
    return ids


def summarize(results: Sequence[TrainResult]) -> dict[str, Any]:
    """Per-seed final mean reward and steps to 0.9 of it, and their mean / std over seeds."""
    per_seed = [
        {  # NaN (no finished episode) as None: what the CLI's JSON prints, and JSON itself
            k: None if isinstance(v, float) and math.isnan(v) else v
            for k, v in {
                "seed": r.config["run"]["seed"],
                "final_mean_reward": r.metrics["final_mean_reward"],
                "steps_to_90pct": r.metrics["steps_to_90pct"],
                "final_success_rate": r.metrics["final_success_rate"],
                "eval_success_rate": r.metrics.get("eval_success_rate"),
                "train_seconds": r.metrics["train_seconds"],
            }.items()
        }
        for r in results
    ]
    # over the seeds that finished an episode; None where none did (no data is not a 0)
    finals = np.array(
        [p["final_mean_reward"] for p in per_seed if p["final_mean_reward"] is not None],
        dtype=np.float64,
    )
    return {
        "seeds": per_seed,
        "mean_final_reward": float(finals.mean()) if len(finals) else None,
        "std_final_reward": float(finals.std()) if len(finals) else None,
    }


def curve_matrix(
    results: Sequence[TrainResult], key: str = "mean_reward", min_episodes: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Steps ``[n]`` and values ``[seeds, n]`` on a common step grid (NaN before any episode,
    and where a window holds fewer than ``min_episodes`` finished episodes)."""
    steps = np.array(sorted({row["step"] for r in results for row in r.curve}), dtype=np.float64)
    mat = np.full((len(results), len(steps)), np.nan)
    for i, r in enumerate(results):
        xs = np.array([row["step"] for row in r.curve])
        ys = np.array(
            [
                row.get(key, np.nan)
                if row.get("episodes", min_episodes) >= min_episodes
                else np.nan
                for row in r.curve
            ],
            dtype=np.float64,
        )
        if len(xs):
            mat[i] = np.interp(steps, xs, ys, left=np.nan, right=ys[-1])
    return steps, mat


LEVEL_STYLES: tuple[tuple[str, str], ...] = (("thesis", "--"), ("optimum", ":"), ("random", "-."))
"""How a reference level is drawn beside the curves: the thesis's figure dashed, the optimum
dotted, a uniformly random agent's dash-dotted (each in its group's colour)."""


def draw_curves(
    ax: Any,
    groups: dict[str, Sequence[TrainResult]],
    key: str = "mean_reward",
    levels: dict[str, dict[str, float | None]] | None = None,
    colors: Sequence[Any] | None = None,
) -> None:
    """Mean and min-max spread over seeds of each group's ``key`` curve on the axes ``ax``, and
    the group's ``levels`` (``LEVEL_STYLES``) as horizontal lines in its colour. Windows of
    fewer than ``MIN_EPISODES`` episodes, which the steps-to-X rule does not count, are drawn
    thin and faint under the solid line of the counted ones (the first windows hold the few
    short, lucky episodes that finished; a task that is never solved has only long ones)."""
    for k, (label, results) in enumerate(groups.items()):
        if not results:
            continue
        steps, mat = curve_matrix(results, key, min_episodes=MIN_EPISODES)
        _, every = curve_matrix(results, key)
        with warnings.catch_warnings():  # all-NaN columns (no episode yet) plot as gaps
            warnings.simplefilter("ignore", RuntimeWarning)
            mean, mean_every = np.nanmean(mat, axis=0), np.nanmean(every, axis=0)
            lo, hi = np.nanmin(mat, axis=0), np.nanmax(mat, axis=0)
        color = None if colors is None else colors[k % len(colors)]
        (line,) = ax.plot(steps, mean, label=label, lw=1.5, color=color)
        ax.plot(steps, mean_every, lw=0.7, alpha=0.4, color=line.get_color())
        ax.fill_between(steps, lo, hi, color=line.get_color(), alpha=0.2, lw=0)
        for name, style in LEVEL_STYLES:
            y = (levels or {}).get(label, {}).get(name)
            if y is not None and np.isfinite(y):
                ax.axhline(y, color=line.get_color(), ls=style, lw=0.8, alpha=0.8)
    ax.set_xlim(left=0)  # a curve that starts late (gaps) still reads from step 0
    ax.xaxis.set_major_formatter(_steps_label)
    ax.set_xlabel("training steps (SMDP decisions over all envs)")
    ax.set_ylabel(key.replace("_", " "))
    ax.grid(alpha=0.3)


def _steps_label(x: float, _pos: int) -> str:
    return f"{x / 1e6:g}M" if x >= 1e6 else f"{x / 1e3:g}k" if x >= 1e3 else f"{x:g}"


def _level_note(names: set[str]) -> str:
    said = {
        "thesis": "dashed: the thesis's figure",
        "optimum": "dotted: the optimum",
        "random": "dash-dot: a random agent",
    }
    parts = [said[n] for n, _ in LEVEL_STYLES if n in names]
    parts.append(f"thin, faint: windows of fewer than {MIN_EPISODES} episodes, not counted")
    # wrapped: one long line ran off both sides of the figure
    return "\n" + textwrap.fill(f"({'; '.join(parts)})", 72)


def plot_curves(
    groups: dict[str, Sequence[TrainResult]],
    path: str | Path,
    title: str = "",
    key: str = "mean_reward",
    levels: dict[str, dict[str, float | None]] | None = None,
) -> Path:
    """Mean and min-max spread over seeds of each group's reward curve (the thesis's Fig. 5).
    ``levels``: per group, ``thesis`` (dashed), ``optimum`` (dotted) and ``random``
    (dash-dotted) drawn as horizontal lines in the group's colour."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    many = len(groups) > 8
    fig, ax = plt.subplots(figsize=(11, 5) if many else (7, 4.2))
    colors = plt.get_cmap("tab20").colors if many else None
    draw_curves(ax, groups, key, levels, colors)
    named = {n for lv in (levels or {}).values() for n, y in lv.items() if y is not None}
    ax.set_title(title + _level_note(named))
    if many:  # a long legend goes beside the plot, not over the curves
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    else:
        ax.legend(fontsize=7, loc="best")
    return _save(fig, path)


def plot_panels(
    panels: dict[str, dict[str, Sequence[TrainResult]]],
    path: str | Path,
    keys: Sequence[str],
    levels: dict[str, dict[str, dict[str, dict[str, float | None]]]] | None = None,
    title: str = "",
) -> Path:
    """One column per panel (e.g. a task: its settings' curves, as in the thesis's Fig. 13), one
    row per curve key; ``levels[panel][key][label]`` as in :func:`plot_curves`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols, rows = max(1, len(panels)), len(keys)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.0 * rows + 0.8), squeeze=False)
    named: set[str] = set()
    for c, (name, groups) in enumerate(panels.items()):
        for r, key in enumerate(keys):
            lv = (levels or {}).get(name, {}).get(key)
            named |= {n for v in (lv or {}).values() for n, y in v.items() if y is not None}
            ax = axes[r][c]
            draw_curves(ax, groups, key, lv)
            ax.xaxis.label.set_size(7)
            if r == 0:
                ax.set_title(name, fontsize=8)
                ax.legend(fontsize=6, loc="best")
    fig.suptitle(title + _level_note(named), fontsize=9)
    return _save(fig, path)


def _save(fig: Any, path: str | Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
