"""A stream file: its tasks, their settings, and the checks that run before anything is trained.

The stream file's format is documented in ``optlib.streams`` and docs/streams.md.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from optlib.adaptation.config import (
    DEFAULT_PRESET,
    PRESETS,
    AgentConfig,
    canonical,
    dotted_name,
    for_env,
    preset,
)
from optlib.annexation.annex import ABSTRACTIONS
from optlib.core import limits
from optlib.core.errors import InvalidInputError, NotFoundError, OptlibError
from optlib.retrieval.topp import TRAIN_TOP_P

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
    "duplicates": str,
    "refit_keys": bool,
}


@dataclass
class TaskSpec:
    """One task of a stream (see the module docstring for the keys)."""

    task: str
    steps: int = 40_000
    options: list[str] | None = None
    retrieval: str = "index"
    """How the task's options are found: ``index`` (the library's retrieval index, top-p over
    what the agent sees of the task's first world; no planner) or ``planner`` (ORACLE, for
    ablations only: the options of the planner's shortest recipe that the library holds)."""
    top_p: float = TRAIN_TOP_P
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
    """Any other field of adaptation's ``AgentConfig``, by its dotted or flat name (e.g.
    ``{base_lr = 1e-3, sil.batch = 64}``)."""
    preset: str = DEFAULT_PRESET
    """Named ``AgentConfig`` overrides (``adaptation.config.PRESETS``), applied before ``config``."""
    duplicates: str = "refuse"
    """What annex does with a learnt subtask that repeats a library option: ``refuse`` the
    task's annexation (the CLI's ``optlib annex`` without ``--force``; the shipped CraftWorld and
    Kitchen streams' figures) or ``skip`` it and annex the task's other subtasks."""
    refit_keys: bool = True
    """After the task, refit the keys of the annexed options it was offered from the agent's
    successful episodes over the stream's tasks so far (OI-HRL's rule; their experience is
    recorded for it), so that what retrieval returns later follows where they were used."""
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
    """``[index]``: budget of the retrieval index fitted when a task retrieves through it
    (``retrieval = "index"``, the default, without explicit ``options``) and the library has
    none (``tasks``, ``epochs``, ``eval_tasks``)."""

    def uses_index(self) -> bool:
        """Whether some task retrieves through the index (so the library needs one)."""
        return any(t.retrieval == "index" and t.options is None for t in self.tasks)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


STREAMS_DIR = Path(__file__).resolve().parent / "data"
"""The shipped stream files (package data; ``experiments/*.toml`` in the checkout link here)."""

_STREAM_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+\-]{0,127}")
"""The option-name rule (``library.store.check_name``) without ``/`` and ``:``: a stream's name
is the folder ``runs/stream/<name>``, so it must never be a path of its own."""

RETRIEVALS = ("index", "planner")
"""A task's ``retrieval``: ``index`` (the default) or ``planner``, an oracle for ablations."""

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
    known = ", ".join(packaged_streams())
    if not str(path).strip():  # Path("") is ".", the current folder
        raise InvalidInputError(f"stream '' names no file (shipped streams: {known})")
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
    if p.is_dir():
        raise InvalidInputError(f"stream file {p} is a folder (shipped streams: {known})")
    if p.exists():  # a FIFO, a device: nothing a stream file can be read from safely
        raise InvalidInputError(f"stream file {p} is not a regular file")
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
    if spec.options is not None:
        if not all(isinstance(o, str) for o in spec.options):
            raise InvalidInputError(f"{where}: options must be a list of option names")
        refs = [o for o in spec.options if "@" in o]
        if refs:  # a stream's options are whatever version the stream's library holds then
            raise InvalidInputError(f"{where}: options take names, not refs ({refs[0]!r})")
        twice = sorted({o for o in spec.options if spec.options.count(o) > 1})
        if twice:
            raise InvalidInputError(f"{where}: options lists {twice[0]!r} twice")
    # The task's agent config, as _train builds it (range, NaN and env checks of every field).
    try:
        validate_for_env(task_config(env, spec, [], 0))
    except (InvalidInputError, NotFoundError) as exc:
        raise InvalidInputError(f"{where}: {exc}") from None
    _check_abstraction(spec, env, where)


def _check_abstraction(spec: TaskSpec, env: str, where: str) -> None:
    """Refuse an abstraction that does not fit the env family's observations, as annex would
    after the task trained: annex's own check, the abstraction applied to an observation of
    the task (``held-object`` reads Kitchen's layout, CraftWorld's is another size)."""
    if spec.abstraction == "none":
        return
    from optlib.adaptation.neural_option import Abstraction
    from optlib.envs.catalog import family

    made = family(env).make_env(spec.task)
    try:
        obs, _ = made.reset(seed=0)
    finally:
        made.close()
    try:
        Abstraction(spec.abstraction)(obs)
    except (InvalidInputError, NotFoundError) as exc:
        raise InvalidInputError(
            f"{where}: abstraction {spec.abstraction!r} does not fit {env}'s observations: {exc}"
        ) from None


def load_stream(path: str | Path) -> StreamSpec:
    """Read and validate a stream file; :class:`InvalidInputError` names the bad entry.

    Everything is checked here, before any library is touched: a bad value in the last task
    must not surface after the first tasks have trained and stored their runs.
    """
    from optlib.envs.catalog import check_task, families, family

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
        known = ", ".join(families())
        raise InvalidInputError(f"stream file {p}: 'env' (an env family: {known}) is required")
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
    known_options = set(api.option_names())
    remove = raw.get("remove", [])
    if not isinstance(remove, list) or not all(isinstance(o, str) for o in remove):
        raise InvalidInputError(f"stream file {p}: remove must be a list of option names")
    for o in remove:
        if o not in known_options:
            raise InvalidInputError(f"stream file {p}: remove lists unknown {env} option {o!r}")
        if remove.count(o) > 1:
            raise InvalidInputError(f"stream file {p}: remove lists {o!r} twice")
    if known_options and known_options <= set(remove):
        raise InvalidInputError(
            f"stream file {p}: remove lists every {env} option (nothing left to start from)"
        )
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
        try:
            check_task(api, spec.task)
        except OptlibError as exc:
            raise InvalidInputError(f"{where}: {exc}") from None
        if spec.preset not in PRESETS:
            raise InvalidInputError(f"{where}: preset must be one of {', '.join(PRESETS)}")
        if spec.learner not in ("rl", "imitation"):
            raise InvalidInputError(f"{where}: learner must be rl or imitation")
        if spec.learner == "imitation" and not remove:
            raise InvalidInputError(
                f"{where}: learner imitation imitates a removed option, and remove lists none"
            )
        if spec.duplicates not in ("refuse", "skip"):
            raise InvalidInputError(f"{where}: duplicates must be refuse or skip")
        if spec.retrieval not in RETRIEVALS:
            raise InvalidInputError(
                f"{where}: retrieval must be index or planner (an oracle, for ablations)"
            )
        if spec.abstraction not in ABSTRACTIONS:
            raise InvalidInputError(
                f"{where}: abstraction must be one of {', '.join(ABSTRACTIONS)}"
            )
        if spec.steps <= 0 or spec.window <= 0 or spec.log_every <= 0:
            raise InvalidInputError(f"{where}: steps, window and log_every must be positive")
        # `optlib train` may skip its evaluation (0), a stream may not: the evaluation's
        # episodes are its success figure, what annex learns from and what retention reruns.
        if spec.eval_episodes < 1:
            raise InvalidInputError(f"{where}: eval_episodes must be >= 1")
        _check_task(spec, env, where)
        for o in spec.options or []:
            if o in remove:
                raise InvalidInputError(f"{where}: option {o!r} is in the stream's remove list")
        if spec.annex and spec.name in known_options:  # before: refused after the training
            why = "is in the stream's remove list" if spec.name in remove else "is taken"
            raise InvalidInputError(
                f"{where}: name {spec.name!r} {why} (a pre-encoded {env} option's name)"
            )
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


_TASK_KEYS = {
    "total_steps": "steps",
    "eval_episodes": "eval_episodes",
    "window": "window",
    "log_every": "log_every",
    "num_envs": "num_envs",
    "mode": "mode",
    "relocate_after_option": "relocate_after_option",
}
"""The ``AgentConfig`` fields that a task key sets (field: the task's key): never in its
``config``."""


def task_config(env: str, spec: TaskSpec, options: list[str], seed: int) -> AgentConfig:
    """The task's ``AgentConfig``: the stream's settings, its preset, then its ``config`` table."""

    kw: dict[str, Any] = {field: getattr(spec, key) for field, key in _TASK_KEYS.items()}
    kw.update(task=spec.task, checkpoint_every=0)
    own = {dotted_name(field): key for field, key in _TASK_KEYS.items()}
    kw.update(preset(spec.preset, env))
    # Keys by flat or dotted name; TOML's dotted keys (``{sil.batch = 16}``) arrive as tables.
    flat = {
        f"{k}.{sub}" if isinstance(v, dict) else k: w
        for k, v in spec.config.items()
        for sub, w in (v.items() if isinstance(v, dict) else [(None, v)])
    }
    for k in flat:
        name = dotted_name(k)
        if name is None or name in ("env", "task", "options", "base", "run.seed"):
            raise InvalidInputError(f"task {spec.task}: config key {k!r} is not settable here")
        # Through config these would bypass the task key's checks and --max-steps, and the
        # stream's figures would read a budget that the run did not have.
        if name in own:
            raise InvalidInputError(
                f"task {spec.task}: config key {k!r} is the task's own key "
                f"{own[name]} (set it in the task, not in config)"
            )
    kw.update(canonical(flat))
    return for_env(env, options=options, base=True, seed=seed, **kw)
