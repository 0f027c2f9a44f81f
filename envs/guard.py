"""A plugin env family behind a guard: its values checked once when it loads, and every failure
of its code said in one line.

A built-in family is optlib's own code: a bug there is a traceback for us to fix. A plugin's is
its author's: they should read which family, which call and what went wrong (exit 2), not a
traceback from deep in a training loop, and never meet a silent fallback. So
:func:`optlib.envs.catalog.family` hands out a plugin as a :class:`GuardedFamily`, after
:func:`check_values` has tried what the contract's names promise (the presence check is
:func:`optlib.envs.contract.check_family`).
"""

from __future__ import annotations

import os
import re
import traceback
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from optlib.core.errors import InvalidInputError, OptlibError
from optlib.core.names import IDENT_RE, NAME_RE
from optlib.core.text import safe_text


class PluginError(InvalidInputError):
    """A plugin family's function raised; ``cause`` is what it raised."""

    def __init__(self, message: str, cause: BaseException | None = None) -> None:
        super().__init__(message)
        self.cause = cause


def call(family: str, name: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)``; anything it raises other than optlib's own errors (a plugin may
    raise ``NotFoundError`` for an unknown task) becomes a :class:`PluginError`."""
    try:
        return fn(*args, **kwargs)
    except OptlibError:
        raise
    except Exception as exc:  # noqa: BLE001 - whatever a plugin raises, said in one line
        shown = ", ".join(safe_text(repr(a))[:40] for a in args)
        raise PluginError(
            f"env family {family!r}: {name}({shown}) raised {type(exc).__name__}: {exc}", exc
        ) from exc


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


def _home(api: Any) -> str | None:
    path = getattr(api, "__file__", None)
    if not path:
        return None
    path = os.path.realpath(path)
    return os.path.dirname(path) if os.path.basename(path) == "__init__.py" else path


def plugin_origin(exc: BaseException) -> str | None:
    """One line for ``exc`` if it was raised inside a loaded plugin's own code (its env's
    ``step`` in the middle of training, say), naming the family and the function; else None
    (a bug of optlib's stays a traceback)."""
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
    """A plugin's module as the rest of optlib sees it: every attribute as it is, except that a
    function's call goes through :func:`call`, and ``plan``'s answers through
    :func:`checked_plans`."""

    def __init__(self, api: Any) -> None:
        self._api = api
        self._family = api.FAMILY
        self._options = frozenset(api.option_names())
        self._wrapped: dict[str, Callable[..., Any]] = {}
        if (home := _home(api)) is not None:
            _PLUGIN_HOMES[home] = self._family

    def __getattr__(self, attr: str) -> Any:
        value = getattr(self._api, attr)  # AttributeError: a hook it lacks (hasattr is False)
        if not callable(value) or isinstance(value, type):
            return value
        if attr not in self._wrapped:
            self._wrapped[attr] = self._wrap(attr, value)
        return self._wrapped[attr]

    def _wrap(self, attr: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        fam = self._family
        if attr == "plan":

            def plan(task: str, *args: Any, **kwargs: Any) -> Any:
                out = call(fam, attr, fn, task, *args, **kwargs)
                return checked_plans(fam, out, self._options, task)

            return plan
        return lambda *args, **kwargs: call(fam, attr, fn, *args, **kwargs)

    def __repr__(self) -> str:
        return f"<env family {self._family!r} (plugin {getattr(self._api, '__name__', '?')})>"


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
    tasks = _names(where, "task_names()", call(fam, "task_names", api.task_names))
    if not tasks:
        raise InvalidInputError(f"env family {where}: task_names() is empty")
    options = set(_names(where, "option_names()", call(fam, "option_names", api.option_names)))
    specs = call(fam, "option_specs", api.option_specs)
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
    sizes = {np.asarray(call(fam, "goal_descriptor", api.goal_descriptor, t)).shape for t in tasks}
    if len(sizes) != 1 or len(next(iter(sizes))) != 1:
        raise InvalidInputError(
            f"env family {where}: goal_descriptor() gives vectors of shapes {sorted(sizes)}; "
            "retrieval needs one 1-D size for every task"
        )
    _check_first_obs(api, where, tasks[0])


def _check_first_obs(api: Any, where: str, task: str) -> None:
    fam = api.FAMILY
    env = call(fam, "make_env", api.make_env, task)
    try:
        obs, _ = call(fam, "reset", env.reset, seed=0)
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
            if callable(fn) and len(got := list(call(fam, hook, fn))) != dim:
                raise InvalidInputError(
                    f"env family {where}: {hook}() has {len(got)} values for an observation of {dim}"
                )
    finally:
        env.close()
