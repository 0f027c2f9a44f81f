"""One door to every env family: tasks, pre-encoded options, planners, env construction.

Each family ``F`` (``craftworld``, ``kitchen``) provides ``optlib.envs.F.api`` with:

* ``FAMILY: str`` and ``GYM_ID: str``
* ``task_names() -> list[str]``
* ``make_env(task: str, **kwargs) -> gymnasium.Env``
* ``option_names() -> list[str]`` and ``option_specs() -> list[dict]`` (library rows of the
  pre-encoded options: name, kind, description, initiation, termination, action_space, tags)
* ``make_option(name: str) -> Option``
* ``plan(task: str, state) -> list[list[str]]`` (option-name sequences that solve the task from
  ``state``; the first is the shortest)
* ``goal_descriptor(task: str) -> numpy.ndarray`` (a fixed-size vector naming the goal, for
  retrieval's query network)
"""

from __future__ import annotations

import importlib
from types import ModuleType

import numpy as np

from optlib.core.errors import InvalidInputError, NotFoundError

ENV_FAMILIES: tuple[str, ...] = ("craftworld", "kitchen")


def family(name: str) -> ModuleType:
    """The ``api`` module of an env family, e.g. ``family("craftworld")``."""
    key = name.lower().replace("-", "").replace("_", "")
    if key not in ENV_FAMILIES:
        raise NotFoundError(f"unknown env {name!r} (known: {', '.join(ENV_FAMILIES)})")
    return importlib.import_module(f"optlib.envs.{key}.api")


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


def reverse_moves(name: str) -> np.ndarray:
    """An env family's move-back table (``[n_actions]``, the action that undoes each, -1 for
    none; ``mask_backtrack``), else an InvalidInputError: the family has no moves."""
    return _extra(name, "reverse_moves", "moves")()
