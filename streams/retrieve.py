"""What a stream's task is offered: the library prepared (the env's options but the removed
ones), its retrieval index fitted over them, and each task's options retrieved through it (or
the planner, an oracle for ablations, or named explicitly)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from optlib.core.errors import NotFoundError
from optlib.core.seeding import world_seed
from optlib.streams.spec import TaskSpec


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
    """ORACLE (``retrieval = "planner"``, for ablations only): the options of the task's
    shortest recipe (the planner's) on the seed's first world."""
    from optlib.envs.catalog import family

    api = family(env)
    e = api.make_env(task)
    e.reset(seed=world_seed(seed, "train", 0))
    plans = api.plan(task, e.unwrapped.state)
    return list(dict.fromkeys(plans[0])) if plans else []


def index_retrieve(
    lib: Any, env: str, task: str, seed: int, top_p: float, hidden: Sequence[str] = ()
) -> list[Any]:
    """Top-p over the env's index for what the agent sees of ``task``'s world ``seed``.

    The query is the instance's observation, goal descriptor and state descriptor, and no
    planner is asked (``retrieval.index.retrieve`` without its oracle ``needed`` column: a
    stream must not know them). One option per role, the most reliable;
    ``hidden`` options (the stream's removed ones) are never returned, their roles answered by
    their other options. The index's training labels came from the planner when it was fitted:
    the one place a stream reads it.
    """
    from optlib.retrieval.index import retrieve

    return retrieve(lib, env, task, seed=seed, top_p=top_p, exclude=list(hidden))


def retrieve_options(
    lib: Any, env: str, spec: TaskSpec, seed: int, hidden: Sequence[str] = ()
) -> tuple[list[str], dict]:
    """The option names task ``spec`` gets from ``lib`` before the stream's annexed ones, and
    how they were found (``mode``: ``index``, ``planner`` - the oracle - or ``explicit``).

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
        return [o for o in recipe if o in held], {
            "mode": "planner",
            "oracle": True,
            "recipe": recipe,
        }
    got = index_retrieve(
        lib, env, spec.task, world_seed(seed, "train", 0), spec.top_p, sorted(hide)
    )
    probs = {r.name: float(r.prob) for r in got}
    names = list(dict.fromkeys(r.name for r in got if r.name not in hide))
    info = {"mode": "index", "oracle": False, "top_p": spec.top_p, "probabilities": probs}
    # the exact versions retrieved where loading by name (the latest) would give another one
    refs = {r.name: r.ref for r in got if r.name in names and lib.get(r.name).ref != r.ref}
    if refs:
        info["refs"] = refs
    roles = {r.name: r.role for r in got if getattr(r, "role", None) not in (None, r.name)}
    if roles:  # answered for a role another option plays too (e.g. a removed option's)
        info["roles"] = roles
    return names, info


def ensure_index(
    lib: Any, env: str, settings: dict[str, Any], seed: int, remove: Sequence[str] = ()
) -> dict[str, Any]:
    """Fit the env's retrieval index over the library's options but the stream's ``remove``d
    ones, unless it has one (the tasks those were needed for are then the index's gap)."""
    from optlib.retrieval.index import fit_index

    try:
        meta, _ = lib.load_index(env)
    except NotFoundError:
        pass
    else:  # the library's own index: say whether it knows the removed options (no gap then)
        cfg = dict(meta.get("config") or {})
        names = {r.rpartition("@")[0] for r in cfg.get("refs", [])}
        return {
            "fitted": False,
            "reason": "exists",
            "indexes_removed": sorted(names & set(remove)),
            "gap_key": cfg.get("gap_key") is not None,
        }
    kw = {k: settings[k] for k in ("tasks", "epochs", "eval_tasks") if k in settings}
    metrics = fit_index(lib, env, seed=seed, exclude=list(remove), **kw)
    nums = {k: v for k, v in metrics.items() if isinstance(v, (int, float))}
    return {"fitted": True, **nums, "excluded": sorted(remove), "gap": metrics.get("gap")}


# -- one task ---------------------------------------------------------------------------------
