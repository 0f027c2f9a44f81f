"""The env-family contract: what a module must provide to be an optlib env family.

A family is a module (CraftWorld's is ``optlib.envs.craftworld.api``). The built-ins and the
families that installed packages declare under the entry-point group ``optlib.envs`` are loaded
and checked the same way (:mod:`optlib.envs.catalog`); a module that lacks a required piece is
refused with an :class:`~optlib.core.errors.InvalidInputError` naming it. docs/envs/plugins.md
walks through a complete minimal family.

The env that ``make_env`` returns is a ``gymnasium.Env`` over a ``Discrete`` action space whose
``unwrapped`` also provides what the SMDP layer and annexation use (:class:`FamilyEnv`).
"""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType
from typing import Any, Protocol, runtime_checkable

import numpy as np

from optlib.core.errors import InvalidInputError
from optlib.envs.options import Option

ENTRY_POINT_GROUP = "optlib.envs"
"""The ``importlib.metadata`` entry-point group a package declares its families under."""


@runtime_checkable
class EnvFamily(Protocol):
    """The required part of a family module (checked by :func:`check_family`)."""

    FAMILY: str
    """The family's name, as commands take it (``--env corridor``)."""

    def task_names(self) -> list[str]:
        """Every named task of the family."""

    def make_env(self, task: str, **kwargs: Any) -> Any:
        """The raw env of ``task`` (a :class:`FamilyEnv`; it counts its own time limit)."""

    def option_names(self) -> list[str]:
        """The names of the pre-encoded options."""

    def option_specs(self) -> list[dict[str, Any]]:
        """Library rows of the pre-encoded options: ``name``, ``kind``, ``description``,
        ``initiation``, ``termination``, ``action_space``, ``tags`` (dict fields JSON-able)."""

    def make_option(self, name: str) -> Option:
        """The pre-encoded option ``name`` (an :class:`~optlib.envs.options.Option`)."""

    def plan(self, task: str, state: Any) -> list[list[str]]:
        """Option-name sequences that solve ``task`` from ``state``, shortest first."""

    def goal_descriptor(self, task: str) -> np.ndarray:
        """A fixed-size float32 vector naming the task's goal (retrieval's query input)."""


class FamilyEnv(Protocol):
    """What ``make_env(task).unwrapped`` provides besides gymnasium's ``reset``/``step``."""

    gamma: float
    """The discount of the env's reward (the SMDP discounts option durations with it)."""

    @property
    def state(self) -> Any:
        """The current state; ``state.obs`` is the observation. Options read it."""

    def teleport(self, option: Option) -> Any:
        """Do ``option``'s subtask in one jump (an ``optlib.envs.smdp.StepOutcome``: a whole
        ``duration`` >= 1 primitive steps, finite rewards; the SMDP layer refuses others)."""

    def wait(self) -> Any:
        """One primitive step that changes nothing (a ``StepOutcome``)."""

    def snapshot(self) -> Any:
        """A copy of the world that :meth:`restore` puts back (annexation's start states)."""

    def restore(self, snap: Any) -> None:
        """Put back a :meth:`snapshot`."""

    def relocate_agent(self, rng: np.random.Generator) -> None:
        """Move the agent to a random free place (annexation's random starts)."""


REQUIRED: tuple[str, ...] = (
    "FAMILY",
    "task_names",
    "make_env",
    "option_names",
    "option_specs",
    "make_option",
    "plan",
    "goal_descriptor",
)
"""The attributes every family defines (``FAMILY`` a string, the others callables)."""

OPTIONAL: dict[str, str] = {
    "GYM_ID": "gymnasium id with a vector entry point (``batched=True`` flat training)",
    "make_smdp_vector": "(task, options, num_envs=, mode=, base=, traces=) -> the SMDP layer "
    "over num_envs worlds in one pass, or None (training's batched collection)",
    "OBS_DIM": "observation size (imitation-learned options)",
    "N_ACTIONS": "primitive action count (imitation-learned options)",
    "symmetries": "() -> (obs_perms [G, obs_dim], act_perms [G, n_actions]) (base_symmetric)",
    "reverse_moves": "() -> [n_actions] the action undoing each, -1 for none (mask_backtrack)",
    "obs_slots": "() -> (kinds, groups, rest): the observation as one-hot slots (base_factored)",
    "move_offsets": "() -> [n_actions, 2] each action's cell offset (dy, dx) (mask_revisit)",
    "obs_feature_names": "() -> a name per observation value (annexation's effect texts)",
    "persistent_features": "() -> bool [obs_dim]: the values an option's effect is read from",
    "visible_effects": "(start, end) -> (start, end) with what only left the view cleared (annex)",
    "lift_held": "(raw_start, raw_end, start, end, names) -> held-object features (annex)",
    "sample_tasks": "(n, rng) -> further task names (retrieval training)",
    "check_task": "(task) -> None, or NotFoundError saying why: accept a task that task_names "
    "lacks (generated ones, e.g. the Kitchen's grammar and a+b composites)",
    "reset_instance": "(env, seed, vary=) -> obs: a varied instance of a task (retrieval data)",
    "state_descriptor": "(state) -> float32 vector of the whole initial world (retrieval query)",
    "shortest_steps": "(state, max_steps) -> primitive steps to the goal (experiments)",
    "finishing_legs": "(state, options, max_steps) -> (fastest clock, lengths of the option runs "
    "that end a fastest path) or None (experiments)",
    "bench": "(**kwargs) -> steps/s figures (optlib bench env)",
    "agent_presets": "() -> {preset: {config field: value}}: the family's additions to the named "
    "presets (its measured best agent as 'default')",
    "agent_base": "() -> {config field: value}: the family's own settings under every preset "
    "(the Kitchen's thesis settings: rollout 10, ...)",
    "index_defaults": "() -> {tasks, epochs, eval_tasks, target_recall}: any of optlib index "
    "fit's budgets measured for the family (the rest: index.FIT_DEFAULTS)",
}
"""The optional hooks: a family without one is refused only by what needs it."""


def check_family(api: ModuleType | Any, where: str) -> None:
    """Refuse ``api`` (from ``where``, e.g. ``entry point corridor = corridor_env``) unless it
    fulfils :class:`EnvFamily`: one :class:`InvalidInputError` naming the first missing piece."""
    for attr in REQUIRED:
        if not hasattr(api, attr):
            raise InvalidInputError(f"env family {where} breaks the contract: it has no {attr}")
        value = getattr(api, attr)
        if attr == "FAMILY":
            if not isinstance(value, str) or not value:
                raise InvalidInputError(
                    f"env family {where} breaks the contract: FAMILY is not a non-empty string"
                )
        elif not callable(value):
            raise InvalidInputError(
                f"env family {where} breaks the contract: {attr} is not callable"
            )
    for attr in (
        "symmetries",
        "reverse_moves",
        "move_offsets",
        "obs_feature_names",
        "persistent_features",
        "visible_effects",
        "lift_held",
        "sample_tasks",
        "check_task",
        "reset_instance",
        "state_descriptor",
        "make_smdp_vector",
        "agent_presets",
        "agent_base",
        "index_defaults",
    ):
        hook: Callable[..., Any] | None = getattr(api, attr, None)
        if hook is not None and not callable(hook):
            raise InvalidInputError(
                f"env family {where} breaks the contract: {attr} is not callable"
            )
