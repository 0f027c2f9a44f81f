"""A plugin env family behind a guard: its values checked once when it loads, and every failure
of its code said in one line.

A built-in family is optlib's own code: a bug there is a traceback for us to fix. A plugin's is
its author's: they should read which family, which function and what went wrong (exit 2), not
a traceback from deep in a training loop, and never meet a silent fallback. So
:func:`optlib.envs.catalog.family` records where a plugin's code lives (:func:`watch`, read by
:func:`plugin_origin` when a command fails), tries what the contract's names promise
(:func:`check_values`; the presence check is :func:`optlib.envs.contract.check_family`), and
hands the plugin out as a :class:`GuardedFamily`, which checks ``plan``'s answers.
"""

from __future__ import annotations

import os
import re
import traceback
from collections.abc import Sequence
from typing import Any

import numpy as np

from optlib.core.errors import InvalidInputError
from optlib.core.names import IDENT_RE, NAME_RE, fold
from optlib.core.text import safe_text


def checked_plans(family: str, plans: Any, options: frozenset[str], task: str) -> Any:
    """``plans`` if it is what ``plan`` promises, a list of option-name lists naming only the
    family's options; else one line (a flat list would be read as one-letter plans)."""
    where = f"env family {family!r}: plan({task!r}, ...)"
    if not isinstance(plans, Sequence) or isinstance(plans, str):
        raise InvalidInputError(f"{where} returned {type(plans).__name__}, not a list of plans")
    for p in plans:
        if isinstance(p, str) or not isinstance(p, Sequence):
            raise InvalidInputError(
                f"{where} returned {safe_text(repr(p))[:40]} as a plan, not a list of option names"
            )
        unknown = [o for o in p if not isinstance(o, str) or o not in options]
        if unknown:
            raise InvalidInputError(f"{where} names unknown option {safe_text(repr(unknown[0]))}")
    return plans


_PLUGIN_HOMES: dict[str, str] = {}
"""Where each loaded plugin's code lives (its module file, or its package's folder) -> family."""


def watch(api: Any) -> None:
    """Record where the plugin ``api``'s code lives (its module file, or its package's folder)."""
    path = getattr(api, "__file__", None)
    if path:
        path = os.path.realpath(path)
        home = os.path.dirname(path) if os.path.basename(path) == "__init__.py" else path
        _PLUGIN_HOMES[home] = api.FAMILY


def plugin_origin(exc: BaseException) -> str | None:
    """One line for ``exc`` if it was raised inside a watched plugin's own code (its
    ``make_env`` at load, its env's ``step`` in the middle of training, here or in a worker
    process), naming the family, the function, the file and the line; else None (a bug of
    optlib's stays a traceback)."""
    frames = [(f.filename, f.lineno, f.name) for f in traceback.extract_tb(exc.__traceback__)]
    remote = getattr(exc.__cause__, "tb", None)  # raised in a worker process: its text
    if isinstance(remote, str):
        frames += [
            (m[1], int(m[2]), m[3])
            for m in re.finditer(r'File "([^"]+)", line (\d+), in (\S+)', remote)
        ]
    for filename, lineno, name in reversed(frames):
        path = os.path.realpath(filename)
        for home, family in _PLUGIN_HOMES.items():
            if path == home or path.startswith(home + os.sep):
                return (
                    f"env family {family!r}: {name}() raised {type(exc).__name__}: {exc} "
                    f"({os.path.basename(path)}, line {lineno})"
                )
    return None


class GuardedFamily:
    """A plugin's module as the rest of optlib sees it: every attribute as it is, but ``plan``,
    whose answers go through :func:`checked_plans` (a wrong plan would mislabel retrieval's
    training and change the base reward silently)."""

    def __init__(self, api: Any) -> None:
        self._api = api
        self._options = frozenset(api.option_names())

    def __getattr__(self, attr: str) -> Any:
        return getattr(self._api, attr)  # AttributeError: a hook it lacks (hasattr is False)

    def plan(self, task: str, *args: Any, **kwargs: Any) -> Any:
        plans = self._api.plan(task, *args, **kwargs)
        return checked_plans(self._api.FAMILY, plans, self._options, task)

    def __repr__(self) -> str:
        return f"<env family {self._api.FAMILY!r} (plugin {getattr(self._api, '__name__', '?')})>"


def _names(where: str, what: str, value: Any) -> list[str]:
    """A list of distinct names under the store's rule (``core.names.NAME_RE``)."""
    if isinstance(value, str) or not isinstance(value, Sequence):
        raise InvalidInputError(
            f"env family {where}: {what} returned {type(value).__name__}, not a list"
        )
    for v in value:
        if not isinstance(v, str) or not NAME_RE.fullmatch(v):
            raise InvalidInputError(
                f"env family {where}: {what} has the name {safe_text(repr(v))}, which breaks the "
                "name rule (a letter or digit, then letters, digits and _ . + : / -)"
            )
    if len(set(value)) != len(value):
        twice = next(v for v in value if list(value).count(v) > 1)
        raise InvalidInputError(f"env family {where}: {what} lists {twice!r} twice")
    return list(value)


def check_values(api: Any, where: str) -> None:
    """Refuse a plugin whose values break the contract, in one line naming the first: FAMILY
    under the identifier rule, as commands fold it; task and option names lists of distinct
    names; one spec per option; a finite numeric goal descriptor of one size for every task;
    the first task's env (:func:`_check_env`) and the hooks' answers (:func:`_check_hooks`).
    What the plugin's own code raises meanwhile is said as :func:`plugin_origin` says it."""
    try:
        _check_values(api, where)
    except InvalidInputError:
        raise
    except Exception as exc:  # noqa: BLE001 - a plugin's value that our checks choked on
        line = plugin_origin(exc)
        raise InvalidInputError(
            line or f"env family {where} breaks the contract: {type(exc).__name__}: {exc}"
        ) from None


def _check_values(api: Any, where: str) -> None:
    fam = api.FAMILY
    if not IDENT_RE.fullmatch(fam):
        raise InvalidInputError(
            f"env family {where}: FAMILY {fam!r} is not an env name (letters, digits and "
            "_ . : / -, no spaces)"
        )
    folded = fold(fam)
    if fam != folded:  # commands fold --env so; records stored under two spellings split
        raise InvalidInputError(
            f"env family {where}: FAMILY {fam!r} is not written as commands read it: "
            f"write {folded!r} (lowercase, no - or _)"
        )
    tasks = _names(where, "task_names()", api.task_names())
    if not tasks:
        raise InvalidInputError(f"env family {where}: task_names() is empty")
    options = _names(where, "option_names()", api.option_names())
    specs = api.option_specs()
    if isinstance(specs, str) or not isinstance(specs, Sequence):
        raise InvalidInputError(f"env family {where}: option_specs() returned no list")
    named = [s.get("name") if isinstance(s, dict) else None for s in specs]
    if None in named:
        raise InvalidInputError(f"env family {where}: option_specs() has a row with no name")
    _names(where, "option_specs()", named)
    if set(named) != set(options):
        odd = sorted(set(named) ^ set(options))[0]
        raise InvalidInputError(
            f"env family {where}: option {odd!r} is in only one of option_names() and "
            "option_specs() (each option needs both)"
        )
    goals = [np.asarray(api.goal_descriptor(t)) for t in tasks]
    sizes = {g.shape for g in goals}
    if len(sizes) != 1 or len(next(iter(sizes))) != 1:
        raise InvalidInputError(
            f"env family {where}: goal_descriptor() gives vectors of shapes {sorted(sizes)}; "
            "retrieval needs one 1-D size for every task"
        )
    numbers = [g.dtype.kind in "biuf" and bool(np.isfinite(g).all()) for g in goals]
    bad = next((t for t, ok in zip(tasks, numbers, strict=True) if not ok), None)
    if bad is not None:
        raise InvalidInputError(
            f"env family {where}: goal_descriptor({bad!r}) is not finite numbers "
            "(retrieval's query reads it as float32)"
        )
    dim = _check_env(api, where, tasks[0], options)
    _check_hooks(api, where, dim)


_SMDP_NEEDS = ("state", "gamma", "teleport", "wait")
"""What the SMDP layer reads of ``make_env(task).unwrapped`` (``contract.FamilyEnv``)."""


def _check_env(api: Any, where: str, task: str, options: list[str]) -> int:
    """``make_env(task)``: a gymnasium env over a ``Discrete`` action space, with what the
    SMDP layer reads; ``reset(seed=0)`` an ``(obs, info)`` pair with ``obs`` inside its
    observation space; ``step`` the 5 values of gymnasium's API; every option an object with
    ``can_start``, ``policy`` and ``should_stop``, ``can_start`` a bool. Returns the obs size."""
    import gymnasium as gym

    env = api.make_env(task)
    try:
        what = f"env family {where}: make_env({task!r})"
        missing = [m for m in ("reset", "step", "close") if not callable(getattr(env, m, None))]
        if missing:
            raise InvalidInputError(f"{what} is not a gymnasium env: it has no {missing[0]}()")
        if not isinstance(getattr(env, "action_space", None), gym.spaces.Discrete):
            raise InvalidInputError(
                f"{what} has action_space {getattr(env, 'action_space', None)}, not Discrete"
            )
        inner = env.unwrapped
        lack = [m for m in _SMDP_NEEDS if not hasattr(inner, m)]
        if lack:
            raise InvalidInputError(f"{what}.unwrapped has no {lack[0]} (contract.FamilyEnv)")
        out = env.reset(seed=0)
        if not (isinstance(out, tuple) and len(out) == 2):
            raise InvalidInputError(f"{what}.reset(seed=0) returns no (obs, info) pair")
        space, obs = env.observation_space, np.asarray(out[0])
        if not space.contains(obs):
            raise InvalidInputError(
                f"{what}.reset() gives an observation of shape {obs.shape}, {obs.dtype}, "
                f"outside its observation_space {space}"
            )
        for name in options:
            opt = api.make_option(name)
            if not all(
                callable(getattr(opt, m, None)) for m in ("can_start", "policy", "should_stop")
            ):
                raise InvalidInputError(
                    f"env family {where}: make_option({name!r}) gives {type(opt).__name__}, not "
                    "an Option (can_start, policy, should_stop)"
                )
            if not isinstance(opt.can_start(inner.state), bool | np.bool_):
                raise InvalidInputError(
                    f"env family {where}: option {name!r}'s can_start() answers no bool"
                )
        step = env.step(0)
        if not (isinstance(step, tuple) and len(step) == 5):
            raise InvalidInputError(
                f"{what}.step() returns {len(step) if isinstance(step, tuple) else 'no'} values, "
                "not gymnasium's 5 (obs, reward, terminated, truncated, info)"
            )
        return int(obs.size)
    finally:
        close = getattr(env, "close", None)
        if callable(close):
            close()


def _check_hooks(api: Any, where: str, dim: int) -> None:
    """The optional hooks' answers: names and a bool mask of the observation's size, the agent
    settings as tables, the index budgets as counts and a recall in (0, 1]."""
    fn = getattr(api, "obs_feature_names", None)
    if callable(fn):
        names = fn()
        if isinstance(names, str) or not all(isinstance(n, str) for n in names):
            raise InvalidInputError(
                f"env family {where}: obs_feature_names() is not a list of names"
            )
        if len(names) != dim:
            raise InvalidInputError(
                f"env family {where}: obs_feature_names() has {len(names)} values for an observation of {dim}"
            )
    fn = getattr(api, "persistent_features", None)
    if callable(fn):
        mask = np.asarray(fn())
        if mask.dtype != bool or mask.shape != (dim,):
            raise InvalidInputError(
                f"env family {where}: persistent_features() has {mask.size} values of "
                f"{mask.dtype} for an observation of {dim} (a bool mask)"
            )
    for hook in ("agent_presets", "agent_base"):
        fn = getattr(api, hook, None)
        table = fn() if callable(fn) else {}
        inner = table.values() if hook == "agent_presets" and isinstance(table, dict) else [{}]
        if not isinstance(table, dict) or not all(isinstance(v, dict) for v in inner):
            raise InvalidInputError(
                f"env family {where}: {hook}() is not a table of "
                + (
                    "presets, each a table of config fields"
                    if hook == "agent_presets"
                    else "config fields"
                )
            )
    fn = getattr(api, "index_defaults", None)
    if callable(fn):
        _check_index_defaults(where, fn())


def _check_index_defaults(where: str, got: Any) -> None:
    what = f"env family {where}: index_defaults()"
    if not isinstance(got, dict):
        raise InvalidInputError(f"{what} is not a table")
    for k, v in got.items():
        if k in ("tasks", "epochs", "eval_tasks"):
            ok = isinstance(v, int) and not isinstance(v, bool) and v >= 1
        elif k == "target_recall":
            ok = isinstance(v, int | float) and not isinstance(v, bool) and 0 < v <= 1
        else:
            raise InvalidInputError(
                f"{what} has the unknown key {k!r} (tasks, epochs, eval_tasks, target_recall)"
            )
        if not ok:
            want = "a count >= 1" if k != "target_recall" else "a recall in (0, 1]"
            raise InvalidInputError(f"{what}: {k} must be {want}, got {safe_text(repr(v))[:30]}")
