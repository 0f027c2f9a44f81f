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
from optlib.core.names import IDENT_RE, NAME_RE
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
    under the identifier rule; task and option names lists of distinct names; one spec per
    option; a goal descriptor of one size for every task; the first task's first observation
    inside its observation space, and the feature hooks' sizes matching it."""
    fam = api.FAMILY
    if not IDENT_RE.fullmatch(fam):
        raise InvalidInputError(
            f"env family {where}: FAMILY {fam!r} is not an env name (letters, digits and "
            "_ . : / -, no spaces)"
        )
    tasks = _names(where, "task_names()", api.task_names())
    if not tasks:
        raise InvalidInputError(f"env family {where}: task_names() is empty")
    options = set(_names(where, "option_names()", api.option_names()))
    specs = api.option_specs()
    if isinstance(specs, str) or not isinstance(specs, Sequence):
        raise InvalidInputError(f"env family {where}: option_specs() returned no list")
    named = [s.get("name") if isinstance(s, dict) else None for s in specs]
    if None in named:
        raise InvalidInputError(f"env family {where}: option_specs() has a row with no name")
    _names(where, "option_specs()", named)
    if set(named) != options:
        odd = sorted(set(named) ^ options)[0]
        raise InvalidInputError(
            f"env family {where}: option {odd!r} is in only one of option_names() and "
            "option_specs() (each option needs both)"
        )
    sizes = {np.asarray(api.goal_descriptor(t)).shape for t in tasks}
    if len(sizes) != 1 or len(next(iter(sizes))) != 1:
        raise InvalidInputError(
            f"env family {where}: goal_descriptor() gives vectors of shapes {sorted(sizes)}; "
            "retrieval needs one 1-D size for every task"
        )
    _check_first_obs(api, where, tasks[0])


def _check_first_obs(api: Any, where: str, task: str) -> None:
    env = api.make_env(task)
    try:
        obs, _ = env.reset(seed=0)
        space = env.observation_space
        obs = np.asarray(obs)
        if not space.contains(obs):
            raise InvalidInputError(
                f"env family {where}: make_env({task!r}).reset() gives an observation of shape "
                f"{obs.shape}, {obs.dtype}, outside its observation_space {space}"
            )
        dim = obs.size
        for hook in ("obs_feature_names", "persistent_features"):
            fn = getattr(api, hook, None)
            if callable(fn) and len(got := list(fn())) != dim:
                raise InvalidInputError(
                    f"env family {where}: {hook}() has {len(got)} values for an observation of {dim}"
                )
    finally:
        env.close()
