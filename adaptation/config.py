"""The augmented agent's configuration: the thesis's algorithm, its run settings and the opt-in
extensions, each a small dataclass; thesis defaults, saved (nested, every field) with every run.

``AgentConfig`` holds the thesis's algorithm; nested in it are ``run`` (:class:`RunConfig`: the
seed, the budget, what is logged and kept) and one small dataclass per extension
(``adaptation.extensions``: ``sil``, ``masks``, ``symmetric``, ``factored``, ``offpolicy``,
``schedule``, ``passes``), each with its own rules. A field is named by its dotted path (``lr``,
``run.seed``, ``sil.batch``); the flat names before (``seed``, ``sil_batch``) are accepted
wherever a name is given (``--set``, streams, presets, stored runs), through :data:`FLAT_NAMES`.

Which implementation runs a config (the fused flat A2C, autograd, the batched env) is chosen by the
code (``AugmentedAgent``, ``Trainer``), not stored: it does not change what is learned.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from optlib.adaptation.extensions import (
    FactoredConfig,
    MaskConfig,
    OffPolicyConfig,
    PassesConfig,
    ScheduleConfig,
    SILConfig,
    SymmetricConfig,
    check_ranges,
    check_types,
)
from optlib.adaptation.presets import DEFAULT_PRESET, PRESETS
from optlib.core import limits
from optlib.core.errors import InvalidInputError

__all__ = [
    "BASE_REWARDS",
    "DEFAULT_PRESET",
    "FLAT_NAMES",
    "PRESETS",
    "SECTIONS",
    "AgentConfig",
    "FactoredConfig",
    "MaskConfig",
    "OffPolicyConfig",
    "PassesConfig",
    "RunConfig",
    "ScheduleConfig",
    "SILConfig",
    "SymmetricConfig",
    "canonical",
    "config_table_markdown",
    "dotted_name",
    "field_docs",
    "field_names",
    "field_type",
    "for_env",
    "preset",
    "stored_field",
    "validate_for_env",
]

BASE_REWARDS = ("shaping", "thesis", "true")
"""Base-reward rules: potential-based shaping (default), the thesis's two cases, raw reward."""


@dataclass
class RunConfig:
    """How a run is carried out and recorded: its seed, budget, logs and checkpoints. None of
    it is the algorithm (beyond the seed drawing its samples)."""

    seed: int = 0
    """Seed of numpy, torch and the envs (env i of n is seeded ``seed * 1000 + i`` while i < 500: ``core.seeding.world_seed``)."""
    total_steps: int = 200_000
    """Training steps = SMDP decisions summed over the parallel envs (the thesis's count)."""
    eval_episodes: int = 100
    """Episodes of the final evaluation pass that records the base network's segments."""
    window: int = 10_000
    """Training steps over which the final mean episode reward is measured (the thesis: 10k)."""
    log_every: int = 2_000
    """Training steps between rows of the CSV / TensorBoard log."""
    checkpoint_every: int = 20_000
    """Training steps between checkpoints (0: only at the end)."""
    threads: int = 1
    """torch threads per worker process (1: seeds run in parallel processes instead)."""
    library: str | None = None
    """Library file of learned options: an unshipped ``options`` entry is a ref there (``x@3``)."""

    def validate(self, prefix: str = "run.") -> None:
        check_types(self, prefix)
        ints = {
            "seed": (0, limits.MAX_SEED),
            "total_steps": (1, limits.MAX_STEPS),
            "eval_episodes": (0, limits.MAX_EPISODES),
            "window": (1, limits.MAX_STEPS),
            "log_every": (1, limits.MAX_STEPS),
            "checkpoint_every": (0, limits.MAX_STEPS),
            "threads": (1, limits.MAX_WORKERS),
        }
        check_ranges(self, prefix, ints)


@dataclass
class AgentConfig:
    """Hyperparameters of the augmented hierarchical A2C agent (defaults: the thesis, CraftWorld;
    ``for_env``: an env family's). Every field, nested ones included, is saved with the run, so a
    stored run says exactly how it was trained."""

    env: str = "craftworld"
    """Env family (``craftworld`` or ``kitchen``)."""
    task: str = "plank"
    """Task name of the env family (e.g. ``plank``, ``bridge``)."""
    options: list[str] = field(default_factory=list)
    """Names of the K options the high-level policy chooses among (in this order)."""
    base: bool = True
    """Add the base network as the K+1-th choice (it plays one primitive action per pick)."""
    mode: str = "teleport"
    """Option execution: ``teleport`` (the thesis: one jump) or ``primitive`` (real actions)."""
    num_envs: int = 10
    """Parallel envs stepping together (the thesis: 10 subprocess envs)."""
    rollout: int = 5
    """SMDP decisions per env between updates (the thesis: 5 CraftWorld, 10 Kitchen)."""
    lr: float = 3e-4
    """RMSprop learning rate of both networks."""
    rms_alpha: float = 0.99
    """RMSprop smoothing constant (Stable-Baselines3's A2C default)."""
    rms_eps: float = 1e-5
    """RMSprop epsilon."""
    max_grad_norm: float = 0.5
    """Gradient clipping: the global norm of each network's gradient is cut to this."""
    gamma: float = 0.99
    """Per primitive step discount; an option of duration d is discounted by ``gamma**d``."""
    gae_lambda: float = 0.99
    """GAE lambda (per SMDP decision)."""
    vf_coef: float = 0.5
    """Value loss coefficient of the high-level critic."""
    ent_coef: float = 0.0
    """Entropy bonus of the high-level policy."""
    hidden: int = 64
    """Width of the two tanh hidden layers of every network (input x 64 x 64 x out)."""
    base_lr: float | None = None
    """RMSprop learning rate of the base network (None: ``lr``)."""
    base_vf_coef: float = 0.5
    """Value loss coefficient of the base network's own critic."""
    base_ent_coef: float = 0.01
    """Entropy bonus of the base actor (keeps its primitive exploration alive)."""
    base_gamma: float | None = None
    """Discount the base network learns with, per primitive step: its GAE, its critic's targets
    and the shaping term (None: ``gamma``). Below ``gamma`` it presses harder for short paths
    (with 0.99 a wasted step costs the base about 1 % of the value); the task, the high level
    and every reported reward keep ``gamma``."""
    base_reward: str = "shaping"
    """Base reward rule: ``shaping`` r + gamma^d V_high(s') - V_high(s) (default, position-free);
    ``thesis`` true reward + V_high(s') unless the missing option is the last one of the recipe
    (needs to know which option is missing: for comparison only); ``true`` the env reward."""
    base_missing_last: bool | None = None
    """For ``base_reward="thesis"``: whether the missing option is the recipe's last one
    (None: worked out from the env's planner and ``options``)."""
    base_shared_critic: bool = False
    """The base network uses the high level's state-value critic instead of its own (the
    thesis, Sec. 4.1: "the same state-value critic as the higher-level network was used for the
    base network too"): its advantages are computed from ``V_high`` and only the high level
    trains that critic. The ``thesis`` preset's ablation; its own critic is the default."""
    relocate_after_option: bool = False
    """After each option during training, move the agent to a random free cell (so the base
    network learns its subtask from everywhere; annexation uses it)."""
    run: RunConfig = field(default_factory=RunConfig)
    """The run's seed, budget, logs and checkpoints (:class:`RunConfig`)."""
    sil: SILConfig = field(default_factory=SILConfig)
    """Self-imitation of the base network (``extensions.SILConfig``; off)."""
    masks: MaskConfig = field(default_factory=MaskConfig)
    """Masks of pointless choices (``extensions.MaskConfig``; off)."""
    symmetric: SymmetricConfig = field(default_factory=SymmetricConfig)
    """The symmetric base (and high-level) networks (``extensions.SymmetricConfig``; off)."""
    factored: FactoredConfig = field(default_factory=FactoredConfig)
    """The base first layer factored over slots (``extensions.FactoredConfig``; off)."""
    offpolicy: OffPolicyConfig = field(default_factory=OffPolicyConfig)
    """Intra-option off-policy base learning (``extensions.OffPolicyConfig``; off)."""
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    """Linear schedules of the base network's rates (``extensions.ScheduleConfig``; constant)."""
    passes: PassesConfig = field(default_factory=PassesConfig)
    """PPO passes over each rollout's base steps (``extensions.PassesConfig``; one: A2C)."""

    def __post_init__(self) -> None:
        for name, cls in SECTIONS.items():  # a section given as a dict (a stored config)
            v = getattr(self, name)
            if isinstance(v, dict):
                setattr(self, name, _section(name, cls, v))
        self.validate()

    @property
    def masks_options(self) -> bool:
        """Whether the high level's choices are masked by the options' initiation sets: with
        ``mask_unavailable`` and the base network only (else a task the options cannot solve
        leaves only harmful choices): training, evaluation, annex replays and references too."""
        return self.masks.unavailable and self.base

    @property
    def masks_base_actions(self) -> bool:
        """Whether a rule masks the base network's primitive actions (``base_masks``)."""
        return self.masks.base_actions

    def validate(self) -> None:
        """Raise :class:`InvalidInputError` naming the first bad field.

        Every field is checked for its type and range (NaN and infinities are refused), then
        each extension's rules with the rest of the config, so a bad ``--set`` value or stream
        ``config`` entry fails here, before the first step.
        """
        check_types(self)
        for name, cls in SECTIONS.items():
            section = getattr(self, name)
            if not isinstance(section, cls):
                raise InvalidInputError(f"{name} must be {cls.__name__}, got {section!r}")
            section.validate(f"{name}.")
        if self.mode not in ("teleport", "primitive"):
            raise InvalidInputError(f"mode {self.mode!r}: expected teleport or primitive")
        if self.base_reward not in BASE_REWARDS:
            raise InvalidInputError(
                f"base_reward {self.base_reward!r}: expected one of {', '.join(BASE_REWARDS)}"
            )
        if not self.options and not self.base:
            raise InvalidInputError("the agent needs at least one option or the base network")
        for name in EXTENSIONS:
            getattr(self, name).check(self)
        ints = {"num_envs": (1, limits.MAX_ENVS), "rollout": (1, 10_000), "hidden": (1, 4_096)}
        check_ranges(
            self,
            ints=ints,
            unit=("gamma", "gae_lambda", "base_gamma"),
            positive=("lr", "base_lr", "rms_eps", "max_grad_norm"),
            non_negative=("vf_coef", "ent_coef", "base_vf_coef", "base_ent_coef"),
        )
        if not 0.0 <= self.rms_alpha < 1.0:
            raise InvalidInputError(f"rms_alpha must be in [0, 1), got {self.rms_alpha}")
        if len(set(self.options)) != len(self.options):
            raise InvalidInputError(f"duplicate option in {self.options}")

    @property
    def steps_per_update(self) -> int:
        return self.num_envs * self.rollout

    def to_dict(self) -> dict[str, Any]:
        """Every field, the sections as nested dicts (what runs and checkpoints store)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AgentConfig:
        """Build from a stored dict: the nested form of :meth:`to_dict`, the flat form of older
        runs (``FLAT_NAMES``) or dotted names; fields it lacks keep their defaults. Unknown
        keys are an error (they would be silently lost); the implementation choices older
        configs stored (``RETIRED``) are dropped."""
        return _build({k: v for k, v in d.items() if k not in RETIRED})

    def replace(self, **changes: Any) -> AgentConfig:
        """A copy with ``changes`` (by any accepted name, as :meth:`from_dict`) applied."""
        return _build({**canonical(self.to_dict()), **canonical(changes)})


SECTIONS: dict[str, type] = {
    "run": RunConfig,
    "sil": SILConfig,
    "masks": MaskConfig,
    "symmetric": SymmetricConfig,
    "factored": FactoredConfig,
    "offpolicy": OffPolicyConfig,
    "schedule": ScheduleConfig,
    "passes": PassesConfig,
}
"""The nested fields of ``AgentConfig`` and their dataclasses."""
EXTENSIONS = tuple(k for k in SECTIONS if k != "run")
"""The sections that are opt-in extensions of the thesis's agent (each with a ``check``)."""

FLAT_NAMES: dict[str, str] = {
    "seed": "run.seed",
    "total_steps": "run.total_steps",
    "eval_episodes": "run.eval_episodes",
    "window": "run.window",
    "log_every": "run.log_every",
    "checkpoint_every": "run.checkpoint_every",
    "threads": "run.threads",
    "library": "run.library",
    "base_sil": "sil.enabled",
    "sil_capacity": "sil.capacity",
    "sil_batch": "sil.batch",
    "sil_updates": "sil.updates",
    "sil_vf_coef": "sil.vf_coef",
    "mask_unavailable": "masks.unavailable",
    "mask_bootstrap": "masks.bootstrap",
    "mask_repeated_noop": "masks.repeated_noop",
    "mask_tried": "masks.tried",
    "mask_tried_after": "masks.tried_after",
    "mask_backtrack": "masks.backtrack",
    "mask_revisit": "masks.revisit",
    "base_symmetric": "symmetric.enabled",
    "high_symmetric": "symmetric.high",
    "base_factored": "factored.enabled",
    "base_factored_width": "factored.width",
    "offpolicy": "offpolicy.enabled",
    "offpolicy_coef": "offpolicy.coef",
    "rho_bar": "offpolicy.rho_bar",
    "base_lr_final": "schedule.base_lr_final",
    "base_ent_coef_final": "schedule.base_ent_coef_final",
    "base_epochs": "passes.epochs",
    "base_clip": "passes.clip",
}
"""The flat config's names (before the sections) -> their dotted homes: accepted everywhere a
field is named, with the same meaning. ``offpolicy`` with a true/false value is
``offpolicy.enabled``; with a table it is the section."""
RETIRED = ("batched", "fused")
"""Flat fields of older configs that were implementation choices, made by the code now
(``Trainer(batched=...)``, ``AugmentedAgent(fused=...)``): dropped when such a config is read."""


def field_names() -> list[str]:
    """Every field's dotted name, in the order of :meth:`AgentConfig.to_dict`."""
    out = []
    for f in dataclasses.fields(AgentConfig):
        if f.name in SECTIONS:
            out += [f"{f.name}.{g.name}" for g in dataclasses.fields(SECTIONS[f.name])]
        else:
            out.append(f.name)
    return out


_FIELDS = frozenset(field_names())


def dotted_name(name: str) -> str | None:
    """The dotted name of a field given by its dotted or flat name, None if there is none."""
    name = FLAT_NAMES.get(name, name)
    return name if name in _FIELDS else None


def field_type(name: str) -> str:
    """The declared type of a field (dotted or flat name) as written: ``float | None``, ..."""
    dotted = dotted_name(name)
    if dotted is None:
        raise InvalidInputError(f"no such config field: {name!r}")
    section, _, leaf = dotted.rpartition(".")
    cls = SECTIONS[section] if section else AgentConfig
    return str(cls.__dataclass_fields__[leaf].type)


def canonical(overrides: dict[str, Any]) -> dict[str, Any]:
    """``overrides`` with every key by its dotted name (a section's table spread into its
    fields), so that layers of overrides merge by field whatever name each used."""
    out: dict[str, Any] = {}
    unknown = []
    for key, value in overrides.items():
        if key in SECTIONS and (isinstance(value, dict) or dataclasses.is_dataclass(value)):
            d = dataclasses.asdict(value) if dataclasses.is_dataclass(value) else value
            for k, v in canonical({f"{key}.{k}": v for k, v in d.items()}).items():
                out[k] = v
            continue
        dotted = dotted_name(key)
        if dotted is None:
            unknown.append(key)
        else:
            out.pop(dotted, None)  # a later name of the same field wins
            out[dotted] = value
    if unknown:
        raise InvalidInputError(f"unknown config field(s): {', '.join(sorted(unknown))}")
    return out


def _section(name: str, cls: type, values: dict[str, Any]) -> Any:
    unknown = sorted(set(values) - set(cls.__dataclass_fields__))
    if unknown:
        raise InvalidInputError(
            f"unknown config field(s): {', '.join(f'{name}.{k}' for k in unknown)}"
        )
    return cls(**values)


def _build(fields: dict[str, Any]) -> AgentConfig:
    core: dict[str, Any] = {}
    sections: dict[str, dict[str, Any]] = {}
    for dotted, value in canonical(fields).items():
        section, _, leaf = dotted.rpartition(".")
        if section:
            sections.setdefault(section, {})[leaf] = value
        else:
            core[dotted] = value
    built = {name: SECTIONS[name](**values) for name, values in sections.items()}
    return AgentConfig(**core, **built)


def stored_field(config: dict[str, Any], name: str, default: Any = None) -> Any:
    """A field of a stored run's config (nested, or the flat form of older runs) by its dotted
    or flat name; ``default`` where the config lacks it."""
    dotted = dotted_name(name) or name
    section, _, leaf = dotted.rpartition(".")
    if section and isinstance(config.get(section), dict):
        return config[section].get(leaf, default)
    flat = next((k for k, v in FLAT_NAMES.items() if v == dotted), dotted)
    return config.get(flat, default)


def preset(name: str, env: str = "craftworld") -> dict[str, Any]:
    """The overrides of a named preset for an env family (a copy, by dotted names), else an
    InvalidInputError naming the known presets."""
    if name not in PRESETS:
        raise InvalidInputError(f"unknown preset {name!r} (known: {', '.join(PRESETS)})")
    from optlib.envs.catalog import agent_presets

    return canonical({**PRESETS[name], **agent_presets(env.lower()).get(name, {})})


def for_env(env: str, **overrides: Any) -> AgentConfig:
    """The thesis's defaults for an env family, with ``overrides`` (any accepted names: core
    fields, flat names, sections as tables; dotted ones through ``**{"sil.batch": 64}``)."""
    from optlib.envs.catalog import agent_base, family

    # the family's own settings (the Kitchen's thesis ones), else the thesis's CraftWorld ones;
    # an unknown family fails here
    base: dict[str, Any] = {"env": family(env).FAMILY, **agent_base(env.lower())}
    return _build({**base, **canonical(overrides)})


def validate_for_env(config: AgentConfig) -> None:
    """What the trainer would refuse about ``config`` once its envs are made (an unknown task,
    a gamma other than the env's, symmetries or move-backs the family lacks), checked now: a
    stream's later task or a worker process must not find it after work was done."""
    from optlib.envs.catalog import check_task, family

    api = family(config.env)
    check_task(api, config.task)
    env = api.make_env(config.task)
    try:
        gamma = float(getattr(env.unwrapped, "gamma", 0.99))
    finally:
        env.close()
    if abs(gamma - config.gamma) > 1e-12:
        raise InvalidInputError(f"gamma {config.gamma} differs from the {config.env} env's {gamma}")
    for section in (config.symmetric, config.factored, config.masks):
        section.check_env(config)


def _docstrings(cls: type) -> dict[str, str]:
    import ast
    import inspect

    tree = ast.parse(inspect.getsource(cls))
    docs: dict[str, str] = {}
    body = tree.body[0].body  # type: ignore[attr-defined]
    for prev, node in zip(body, body[1:], strict=False):
        if (
            isinstance(prev, ast.AnnAssign)
            and isinstance(prev.target, ast.Name)
            and isinstance(node, ast.Expr)
            and isinstance(node.value, ast.Constant)
            and isinstance(node.value.value, str)
        ):
            docs[prev.target.id] = " ".join(node.value.value.split())
    return docs


def field_docs() -> dict[str, str]:
    """Field name (dotted) -> its docstring (for the docs page and ``optlib train --help``);
    a section's own name -> its docstring too."""
    docs = _docstrings(AgentConfig)
    for name, cls in SECTIONS.items():
        docs.update({f"{name}.{k}": v for k, v in _docstrings(cls).items()})
    return docs


def config_table_markdown() -> str:
    """The config reference as a Markdown table (docs/adaptation.md embeds it; a test checks)."""
    defaults = AgentConfig().to_dict()
    kitchen = for_env("kitchen").to_dict()
    docs = field_docs()
    flat = {v: k for k, v in FLAT_NAMES.items()}
    lines = [
        "| field | flat name | default (CraftWorld) | Kitchen | meaning |",
        "|---|---|---|---|---|",
    ]
    for name in field_names():
        a, b = stored_field(defaults, name), stored_field(kitchen, name)
        kb = "" if a == b else f"`{b!r}`"
        old = f"`{flat[name]}`" if name in flat else ""
        lines.append(f"| `{name}` | {old} | `{a!r}` | {kb} | {docs.get(name, '')} |")
    return "\n".join(lines)
