"""Table 2's steps column on the very worlds the agent played: each solved episode of a run's
final window beside the shortest primitive path from the world it started in.

An oracle column, computed after the run. The trainer only records where each episode of its
last window began (``envs.starts``: the seed or the generator state before the reset); here each
of those worlds is rebuilt and searched exhaustively (the family's ``shortest_steps``). The
ratio is the mean length of the solved episodes over the mean shortest of the same episodes.
A run folder keeps the searches (:data:`CACHE`), keyed by the starts they belong to, so that
reading a finished run again does not search again.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from optlib.adaptation.checkpoint import write_atomic
from optlib.core.errors import IntegrityError

CACHE = "window-shortest.json"
"""Per run folder: the shortest path of each solved window episode, and the starts' digest."""


def _digest(solved: list[dict[str, Any]]) -> str:
    text = json.dumps([[w["steps"], w["start"]] for w in solved], sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def shortest_of_starts(env: str, task: str, starts: list[dict[str, Any]]) -> list[int | None]:
    """The shortest primitive path (steps) from each start's world; None where the search finds
    no way to the goal within the episode's limit."""
    from optlib.envs.catalog import family
    from optlib.envs.starts import reset_to_start

    api = family(env)
    e = api.make_env(task)
    out = []
    for start in starts:
        reset_to_start(e, start)
        out.append(api.shortest_steps(e, e.max_steps))
    return out


def search_window(result: Any, run_dir: str | Path | None) -> None:
    """Fill ``run_dir``'s cache with the searches of a finished run's window (``TrainResult``):
    a training worker's last step (``runner.run_jobs(then=...)``), so that the searches of the
    runs that finish early share the pool with those still training."""
    if run_dir is not None and result.window:
        paired_steps(result.config["env"], result.config["task"], result.window, run_dir)


def paired_steps(
    env: str, task: str, window: list[dict[str, Any]], run_dir: str | Path | None = None
) -> dict[str, Any] | None:
    """``steps`` (mean primitive length of the window's solved episodes), ``shortest`` (mean
    shortest path of the same episodes' worlds), ``ratio`` and ``episodes``; None when no solved
    episode has a recorded start. ``run_dir`` caches the searches (:data:`CACHE`)."""
    solved = [w for w in window if w["success"]]
    if not solved:
        return None
    digest = _digest(solved)
    cache = None if run_dir is None else Path(run_dir) / CACHE
    shortest: list[int | None] | None = None
    if cache is not None and cache.exists():
        kept = json.loads(cache.read_text())
        if kept.get("digest") == digest:
            shortest = kept["shortest"]
    if shortest is None:
        shortest = shortest_of_starts(env, task, [w["start"] for w in solved])
        if cache is not None:
            body = json.dumps({"digest": digest, "shortest": shortest}).encode()
            write_atomic(cache, body, fsync=False)
    pairs = [(w["steps"], s) for w, s in zip(solved, shortest, strict=True) if s is not None]
    if len(pairs) < len(solved):  # a solved world always has a path: the replay went wrong
        raise IntegrityError(
            f"{len(solved) - len(pairs)} solved {task} episodes replay to unsolvable worlds"
        )
    steps = sum(p[0] for p in pairs) / len(pairs)
    best = sum(p[1] for p in pairs) / len(pairs)
    return {"steps": steps, "shortest": best, "ratio": steps / best, "episodes": len(pairs)}
