"""One door to every env family: tasks, pre-encoded options, planners, env construction.

A family is a module fulfilling :class:`optlib.envs.contract.EnvFamily` (the required part):

* ``FAMILY: str``
* ``task_names() -> list[str]``
* ``make_env(task: str, **kwargs) -> gymnasium.Env`` (see :class:`~optlib.envs.contract.FamilyEnv`)
* ``option_names() -> list[str]`` and ``option_specs() -> list[dict]`` (library rows of the
  pre-encoded options: name, kind, description, initiation, termination, action_space, tags)
* ``make_option(name: str) -> Option``
* ``plan(task: str, state) -> list[list[str]]`` (option-name sequences that solve the task from
  ``state``; the first is the shortest)
* ``goal_descriptor(task: str) -> numpy.ndarray`` (a fixed-size vector naming the goal, for
  retrieval's query network)

and optional hooks (``symmetries``, ``reverse_moves``, ``obs_feature_names``, ...: see
:data:`optlib.envs.contract.OPTIONAL`). The built-ins (CraftWorld, Kitchen: :data:`BUILTINS`)
and the families installed packages declare under the entry-point group ``optlib.envs``
(``name = "module"``) come from one discovery (:func:`families`) and one check
(:func:`~optlib.envs.contract.check_family`): a family that breaks the contract is refused with
one line naming what it lacks, never skipped.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
from importlib.metadata import entry_points
from types import ModuleType
from typing import Any

import numpy as np

from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.core.names import fold
from optlib.envs.contract import ENTRY_POINT_GROUP, check_family
from optlib.envs.guard import GuardedFamily, check_values, watch

BUILTINS: dict[str, str] = {
    "craftworld": "optlib.envs.craftworld.api",
    "kitchen": "optlib.envs.kitchen.api",
}
"""The built-in families: name -> module, loaded as the entry points are. MiniGrid/BabyAI
(``minigrid``) is one of them when its optional package is installed (:data:`EXTRAS`)."""

EXTRAS: dict[str, tuple[str, str, str]] = {
    "minigrid": ("optlib.envs.minigrid.api", "minigrid", "optlib[minigrid]"),
}
"""Built-in families that need an optional package: name -> (module, the package it imports,
the extra that installs it). Listed only when the package is importable; otherwise
:func:`family` refuses the name with one line saying what to install."""


def _installed(package: str) -> bool:
    try:
        return importlib.util.find_spec(package) is not None
    except (ImportError, ValueError):  # a broken or blocked package counts as missing
        return False


for _name, (_module, _package, _) in EXTRAS.items():
    if _installed(_package):
        BUILTINS[_name] = _module

ENV_FAMILIES: tuple[str, ...] = tuple(BUILTINS)
"""The built-in family names (every family, plugins included: :func:`families`)."""

_LOADED: dict[tuple[str, str], ModuleType] = {}


_SOURCES: tuple[tuple[str, ...], dict[str, tuple[str, str, str | None]]] | None = None


def _sources() -> dict[str, tuple[str, str, str | None]]:
    """Family name -> (module, where it was declared, why it is refused or None): the
    built-ins, then the entry points. Nothing raises here (the CLI lists the names while it
    starts); :func:`family` raises the refusal. Scanning the entry points takes milliseconds
    and ``family`` sits in loops, so the scan is kept until ``sys.path`` changes.
    ``OPTLIB_PLUGINS=0`` leaves the entry points out: the built-ins alone (a broken plugin
    set aside, or docs/cli.md rendered as a fresh clone has it)."""
    global _SOURCES
    plugins = os.environ.get("OPTLIB_PLUGINS", "1") != "0"
    path = (*sys.path, str(plugins))
    if _SOURCES is not None and _SOURCES[0] == path:
        return _SOURCES[1]
    out: dict[str, tuple[str, str, str | None]] = {
        name: (module, "built-in", None) for name, module in BUILTINS.items()
    }
    for ep in entry_points(group=ENTRY_POINT_GROUP) if plugins else ():
        key = fold(ep.name)
        dist = getattr(ep.dist, "name", None) or "an installed package"
        where = f"entry point {ep.name} = {ep.value} (from {dist})"
        if key in EXTRAS and key not in out:  # the optional built-in's name, not installed
            out[key] = (
                ep.value,
                where,
                f"{where}: the env family name {key!r} is the built-in "
                f"one's (pip install '{EXTRAS[key][2]}')",
            )
            continue
        if key in out and out[key][0] != ep.value:
            # Two modules behind one name: refuse the name rather than pick one silently.
            module, first, _ = out[key]
            why = f"{where}: the env family {key!r} is already {first}"
            out[key] = (module, first, why)
            continue
        out.setdefault(key, (ep.value, where, None))
    _SOURCES = (path, out)
    return out


def families() -> list[str]:
    """Every env family's name: the built-ins, then the installed plugins (sorted).

    Only names: nothing is imported (``family`` loads and checks one)."""
    src = _sources()
    return [*BUILTINS, *sorted(k for k in src if k not in BUILTINS)]


def family(name: str) -> ModuleType | GuardedFamily:
    """The module of an env family, checked against the contract, e.g. ``family("craftworld")``.

    Unknown -> NotFoundError listing the families; a module that cannot be imported or breaks
    the contract -> InvalidInputError naming the missing piece."""
    if not isinstance(name, str):
        raise InvalidInputError(f"an env family is named by a string, not {name!r}")
    src = _sources()
    key = fold(name)
    if key not in src:
        if key in EXTRAS:
            raise InvalidInputError(
                f"the {key} env family needs the {EXTRAS[key][1]} package: "
                f"pip install '{EXTRAS[key][2]}'"
            )
        raise NotFoundError(f"unknown env {name!r} (known: {', '.join(families())})")
    module, where, refused = src[key]
    if refused is not None:
        raise InvalidInputError(refused)
    cached = _LOADED.get((key, module))
    if cached is not None:
        return cached
    where = f"{key!r} ({where})" if where != "built-in" else repr(key)
    path, _, attr = module.partition(":")
    try:
        api = importlib.import_module(path)
        for part in filter(None, attr.split(".")):
            api = getattr(api, part)
    except Exception as exc:  # noqa: BLE001 - any failure to load is the plugin's, said in one line
        raise InvalidInputError(
            f"env family {where} cannot be loaded: {type(exc).__name__}: {exc}"
        ) from None
    check_family(api, where)
    if fold(api.FAMILY) != key:  # records name the family by FAMILY: it must be this name
        raise InvalidInputError(
            f"env family {where} breaks the contract: FAMILY is {api.FAMILY!r}, not {key!r}"
        )
    if key not in BUILTINS:  # a plugin: its failures said in one line, its values tried once
        watch(api)
        check_values(api, where)
        api = GuardedFamily(api)
    _LOADED[(key, module)] = api
    return api


def check_task(api: ModuleType | GuardedFamily, task: Any) -> None:
    """Refuse a task that the family of ``api`` lacks, in one line (NotFoundError): one of its
    ``task_names`` or, through its optional ``check_task`` hook, one it generates (the
    Kitchen's grammar and composites). Every command that takes ``--task`` asks this."""
    if not isinstance(task, str):
        raise InvalidInputError(f"a task is named by a string, not {task!r}")
    names = api.task_names()
    if task in names:
        return
    hook = getattr(api, "check_task", None)
    if hook is not None:
        hook(task)
        return
    more = (
        f", ... {len(names)} in all: optlib envs tasks --env {api.FAMILY}" if len(names) > 5 else ""
    )
    raise NotFoundError(f"unknown {api.FAMILY} task {task!r} (known: {', '.join(names[:5])}{more})")


def _extra(name: str, attr: str, what: str):
    """An optional function of an env family's api, else an InvalidInputError naming it."""
    api = family(name)
    if not hasattr(api, attr):
        raise InvalidInputError(f"the {name} env family has no {what}")
    return getattr(api, attr)


def symmetries(name: str) -> tuple[np.ndarray, np.ndarray]:
    """An env family's symmetries ``(obs_perms [G, obs_dim], act_perms [G, n_actions])`` (e.g.
    ``envs.craftworld.symmetry``), else an InvalidInputError: the family has none."""
    return _extra(name, "symmetries", "symmetries")()


def obs_slots(name: str) -> tuple[int, tuple[int, ...], int]:
    """An env family's observation as slots (``base_factored``): ``(kinds, groups, rest)``, the
    observation being ``sum(groups)`` one-hot slots of ``kinds`` values each, group after group,
    then ``rest`` plain values; else an InvalidInputError: the family has no slots."""
    return _extra(name, "obs_slots", "observation slots")()


def _table_hook(name: str, hook: str) -> dict[str, Any]:
    """A family's answer to an optional table hook (``{}`` where it declares none)."""
    api = family(name)
    return dict(getattr(api, hook)()) if hasattr(api, hook) else {}


def agent_presets(name: str) -> dict[str, dict[str, Any]]:
    """A family's additions to the named agent presets."""
    return _table_hook(name, "agent_presets")


def agent_base(name: str) -> dict[str, Any]:
    """A family's own agent settings under every preset."""
    return _table_hook(name, "agent_base")


def index_defaults(name: str) -> dict[str, Any]:
    """A family's measured ``optlib index fit`` budgets."""
    return _table_hook(name, "index_defaults")


def reverse_moves(name: str) -> np.ndarray:
    """An env family's move-back table (``[n_actions]``, the action that undoes each, -1 for
    none; ``mask_backtrack``), else an InvalidInputError: the family has no moves."""
    return _extra(name, "reverse_moves", "moves")()


def move_offsets(name: str) -> np.ndarray:
    """An env family's move table (``[n_actions, 2]``, the cell offset ``(dy, dx)`` of each
    action, (0, 0) for none; ``mask_revisit``), else an InvalidInputError: it has no moves."""
    return _extra(name, "move_offsets", "moves")()
