"""The libraries of a stream's seeds: where each one lives (``--db`` for the first seed,
``OUT/seed-<s>.db`` for the others), the checks made before anything is written, and the mark that lets a rerun
replace only the libraries this stream created (:data:`STREAM_RUN_KIND`).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.streams.spec import StreamSpec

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
    spec: StreamSpec, db: str | Path | None, seeds: Sequence[int], out_dir: Path
) -> tuple[list[Path], list[int]]:
    """Each seed's library path (in the order of ``seeds``), and the positions of the seeds
    whose library the stream makes afresh in OUT; ``db`` is the first seed's.

    Refuses (before anything is written) a ``db`` that cannot be opened or created, a ``db``
    that is one of the stream's own per-seed files, and an existing per-seed file that this
    stream did not create.
    """
    paths = [out_dir / f"seed-{s}.db" for s in seeds]
    owned = list(range(len(paths)))
    if db is not None:
        paths[0], owned = Path(db), owned[1:]
        if not _is_memory(db):
            own = {paths[s].resolve(): s for s in owned}
            if paths[0].resolve() in own:
                mine = seeds[own[paths[0].resolve()]]
                raise InvalidInputError(
                    f"--db {db} is the stream's own library of seed {mine}, "
                    "which a run makes afresh: give another --db or --out"
                )
            from optlib.library.store import OptionLibrary

            # checked now, not after the first task trained; grown later, never replaced
            OptionLibrary.check_openable(paths[0])
    for s in owned:
        p = paths[s]
        if (p.exists() or p.is_symlink()) and not (p.is_file() and _made_by(p, spec.name)):
            raise InvalidInputError(
                f"{p} exists and was not made by stream {spec.name!r}: remove it or give "
                "another --out (a stream only replaces the libraries it created)"
            )
    return paths, owned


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
    """A task's explicit ``options`` must be in its library before it runs, or be a name an
    earlier task's annex may give it: the task's ``name`` (numbered ``NAME_2``...), or, after
    a task that annexes unnamed, a default name (``make_...``, ``clear_...``: known once
    annexed). Checked now, before the first task trains."""
    from optlib.annexation.segments import SLUG_PREFIXES
    from optlib.envs.catalog import family
    from optlib.library.store import OptionLibrary

    held = set(family(spec.env).option_names())
    if db is not None and not _is_memory(db) and Path(db).exists():
        with OptionLibrary.open(db, readonly=True) as lib:
            held |= {r.name for r in lib.find(env=spec.env)}
    held -= set(spec.remove)
    landing: list[str] = []  # names given to earlier annexes: NAME, or NAME_1, NAME_2 ...
    unnamed = False  # an earlier task annexes under its effects' names

    def may_hold(o: str) -> bool:
        if o in held or (unnamed and o.startswith(SLUG_PREFIXES)):
            return True
        return any(o == n or re.fullmatch(rf"{re.escape(n)}_\d+", o) for n in landing)

    for t in spec.tasks:
        if t.options is not None:
            missing = [o for o in t.options if not may_hold(o)]
            if missing:
                raise NotFoundError(
                    f"task {t.task}: options not in the library (or removed by the stream): "
                    f"{missing}"
                )
        if t.annex and t.name is None:  # named by their effects: known only once annexed
            unnamed = True
        elif t.annex:
            landing.append(t.name)


def set_stream_status(lib: Any, stream: str, status: str, metrics: dict | None = None) -> None:
    """End the seed's running row of ``stream`` in ``lib``: ``finished``, ``failed``, ``killed``."""
    for r in lib.runs(kind=STREAM_RUN_KIND):
        if r.status == "running" and r.config.get("stream") == stream:
            lib.update_run(r.id, status=status, metrics=metrics)


def end_stream_run(stream: str, lib_path: Path, status: str) -> None:
    """:func:`set_stream_status` on the library file of a seed that raised (best effort)."""
    from optlib.library.store import OptionLibrary

    try:
        with OptionLibrary.open(lib_path, create=False) as lib:
            set_stream_status(lib, stream, status)
    except Exception:  # noqa: BLE001, S110 - a library that cannot be opened keeps its row
        pass
