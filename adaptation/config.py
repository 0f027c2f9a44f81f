"""The augmented agent's configuration: one dataclass, thesis defaults, saved with every run."""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from optlib.core import limits
from optlib.core.errors import InvalidInputError

BASE_REWARDS = ("shaping", "thesis", "true")
"""Base-reward rules: potential-based shaping (default), the thesis's two cases, raw reward."""

INT_RANGES: dict[str, tuple[int, int]] = {
    "seed": (0, limits.MAX_SEED),
    "total_steps": (1, limits.MAX_STEPS),
    "num_envs": (1, limits.MAX_ENVS),
    "rollout": (1, 10_000),
    "hidden": (1, 4_096),
    "window": (1, limits.MAX_STEPS),
    "threads": (1, limits.MAX_WORKERS),
    "base_epochs": (1, 100),
    "sil_capacity": (1, 10_000_000),
    "sil_batch": (1, 100_000),
    "sil_updates": (1, 100),
    "eval_episodes": (0, limits.MAX_EPISODES),
    "log_every": (1, limits.MAX_STEPS),
    "checkpoint_every": (0, limits.MAX_STEPS),
}
"""The accepted range of every integer field (both ends included)."""
POSITIVE_FLOATS = ("lr", "base_lr", "rms_eps", "max_grad_norm", "rho_bar")
NON_NEGATIVE_FLOATS = (
    "base_lr_final",
    "vf_coef",
    "ent_coef",
    "base_vf_coef",
    "base_ent_coef",
    "base_ent_coef_final",
    "sil_vf_coef",
    "offpolicy_coef",
)


@dataclass
class AgentConfig:
    """Hyperparameters of the augmented hierarchical A2C agent (defaults: the thesis, CraftWorld).

    Every field is saved in the run's config in the library, so a stored run says exactly how it
    was trained. ``for_env`` returns the thesis's defaults for an env family.
    """

    env: str = "craftworld"
    """Env family (``craftworld`` or ``kitchen``)."""
    task: str = "plank"
    """Task name of the env family (e.g. ``plank``, ``bridge``)."""
    options: list[str] = field(default_factory=list)
    """Names of the K options the high-level policy chooses among (in this order)."""
    library: str | None = None
    """Library file that learned (annexed) options are loaded from: an entry of ``options`` that
    the env family does not ship is read there as a library ref (``name``, ``name@3``)."""
    base: bool = True
    """Add the base network as the K+1-th choice (it plays one primitive action per pick)."""
    mode: str = "teleport"
    """Option execution: ``teleport`` (the thesis: one jump) or ``primitive`` (real actions)."""
    seed: int = 0
    """Seed of numpy, torch and the envs (env i of n is seeded ``seed * 1000 + i``)."""
    total_steps: int = 200_000
    """Training steps = SMDP decisions summed over the parallel envs (the thesis's count)."""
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
    base_lr_final: float | None = None
    """If set, the base network's learning rate falls linearly from ``base_lr`` to this value
    over ``total_steps`` (smaller late updates); None: constant."""
    base_vf_coef: float = 0.5
    """Value loss coefficient of the base network's own critic."""
    base_ent_coef: float = 0.01
    """Entropy bonus of the base actor (keeps its primitive exploration alive)."""
    base_ent_coef_final: float | None = None
    """If set, the base entropy bonus falls linearly from ``base_ent_coef`` to this value over
    ``total_steps`` (less random wandering once the subtask is learnt); None: constant."""
    base_epochs: int = 1
    """Passes over each rollout's base-network steps (1: A2C; more: PPO's clipped surrogate on
    the later passes, re-using each sample)."""
    base_clip: float = 0.2
    """PPO clip range of the later passes (``base_epochs > 1``)."""
    base_symmetric: bool = False
    """Make the base network's actor and critic equivariant under the env's symmetries
    (CraftWorld: the grid's 8 reflections and rotations; ``networks.SymmetricMLP``): every
    sample teaches all eight views at once, at 8x the base network's compute. Envs without
    symmetries (the Kitchen) refuse it."""
    base_shared_critic: bool = False
    """The base network uses the high level's state-value critic instead of its own (the
    thesis, Sec. 4.1: "the same state-value critic as the higher-level network was used for the
    base network too"): its advantages are computed from ``V_high`` and only the high level
    trains that critic. The ``thesis`` preset's ablation; its own critic is the default."""
    base_sil: bool = False
    """Self-imitation for the base network (Oh et al. 2018; ``adaptation.sil``): after each
    update, ``sil_updates`` more steps on a replay of its own decisions from terminated
    episodes, imitating those whose actual return beat the current value ``(R - V(s))+``
    (with ``shaping``, V = V_high + V_base). Not with the thesis's rule or the batched flat
    agent; without the base network it does nothing."""
    sil_capacity: int = 10_000
    """Base decisions the self-imitation replay keeps (the oldest go first)."""
    sil_batch: int = 32
    """Replay samples per self-imitation step."""
    sil_updates: int = 1
    """Self-imitation steps after each update."""
    sil_vf_coef: float = 0.01
    """Weight of the self-imitation value loss ``(R - V)+^2 / 2`` (the paper's 0.01)."""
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
    offpolicy: bool = False
    """Intra-option off-policy learning of the base network from the options' primitive actions
    (needs ``mode="primitive"``), weighted by truncated importance ratios."""
    offpolicy_coef: float = 1.0
    """Weight of the off-policy base loss relative to the on-policy one."""
    rho_bar: float = 1.0
    """Truncation of the importance ratios pi_base(a|s) / mu(a|s) (V-trace's rho-bar)."""
    mask_unavailable: bool = False
    """Mask the options that are not available in the state (their initiation sets,
    ``Option.available``: e.g. ``get_wood`` while wood is held) out of the high-level policy, so
    that it cannot idle on pointless choices. Only with the base network: without it, a task the
    options cannot solve would leave only harmful choices (extra pick-ups) unmasked. Off by
    default: the thesis's agent chooses freely."""
    mask_repeated_noop: bool = False
    """Mask the base network's last primitive action while it has left the observation
    unchanged (a blocked move, a USE on nothing), so a memoryless policy cannot loop on it
    (``adaptation.noop``; sound where repeating such an action is sure to do nothing again,
    as in CraftWorld). Annexed options keep the rule."""
    mask_backtrack: bool = False
    """Mask, after a move of the base network that changed the observation, the move straight
    back for the next decision (``adaptation.noop``; the env family's ``reverse_moves``, so
    CraftWorld only): a shortest path never steps straight back there, and a memoryless policy
    loses its commonest loop. Annexed options keep the rule."""
    relocate_after_option: bool = False
    """After each option during training, move the agent to a random free cell (so the base
    network learns its subtask from everywhere; annexation uses it)."""
    batched: bool = False
    """Flat agent only (no options, base on): step the env family's batched numpy env
    (``vector_entry_point``) instead of ``num_envs`` single envs - the same transitions, faster;
    such runs cannot be checkpointed for ``resume``."""
    fused: bool = True
    """Flat agent only (no options, base on, the env's reward, one pass): act and update through
    ``adaptation.fused`` (numpy on the torch networks' memory, no autograd, first layers on the
    observed input columns only) - the same update to float rounding, faster. False: torch's
    autograd, as every other agent."""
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

    def __post_init__(self) -> None:
        self.validate()

    @property
    def masks_base_actions(self) -> bool:
        """Whether a rule masks the base network's primitive actions (``base_masks``)."""
        return self.mask_repeated_noop or self.mask_backtrack

    def validate(self) -> None:
        """Raise :class:`InvalidInputError` naming the first bad field.

        Every field is checked for its type and range (NaN and infinities are refused), so a
        bad ``--set`` value or stream ``config`` entry fails here, before the first step.
        """
        self._validate_types()
        if self.mode not in ("teleport", "primitive"):
            raise InvalidInputError(f"mode {self.mode!r}: expected teleport or primitive")
        if self.base_reward not in BASE_REWARDS:
            raise InvalidInputError(
                f"base_reward {self.base_reward!r}: expected one of {', '.join(BASE_REWARDS)}"
            )
        if self.offpolicy and self.mode != "primitive":
            raise InvalidInputError("offpolicy learning needs mode='primitive' (option traces)")
        if self.offpolicy and not self.base:
            raise InvalidInputError("offpolicy learning needs the base network (base=True)")
        if self.batched and (self.options or not self.base):
            raise InvalidInputError("batched=True is for the flat agent: no options, base on")
        if not self.options and not self.base:
            raise InvalidInputError("the agent needs at least one option or the base network")
        if self.base_sil and self.base and (self.base_reward == "thesis" or self.batched):
            raise InvalidInputError("base_sil needs the shaping or true reward and single envs")
        if self.base_shared_critic and self.base and (self.base_sil or self.offpolicy):
            raise InvalidInputError(
                "base_shared_critic cannot be combined with base_sil or offpolicy (they train "
                "the base network's own critic)"
            )
        if not 0.0 < self.base_clip < 1.0:
            raise InvalidInputError(f"base_clip must be in (0, 1), got {self.base_clip}")
        for name, (lo, hi) in INT_RANGES.items():
            v = getattr(self, name)
            if not lo <= v <= hi:
                raise InvalidInputError(f"{name} must be in [{lo}, {hi}], got {v}")
        for name in ("gamma", "gae_lambda", "base_gamma"):
            v = getattr(self, name)
            if v is not None and not 0.0 <= v <= 1.0:
                raise InvalidInputError(f"{name} must be in [0, 1], got {v}")
        if not 0.0 <= self.rms_alpha < 1.0:
            raise InvalidInputError(f"rms_alpha must be in [0, 1), got {self.rms_alpha}")
        for name in POSITIVE_FLOATS:
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise InvalidInputError(f"{name} must be positive, got {v}")
        for name in NON_NEGATIVE_FLOATS:
            v = getattr(self, name)
            if v is not None and not v >= 0:
                raise InvalidInputError(f"{name} must be >= 0, got {v}")
        if len(set(self.options)) != len(self.options):
            raise InvalidInputError(f"duplicate option in {self.options}")

    def _validate_types(self) -> None:
        # From a stream file's ``config`` table or a stored dict any value can arrive: a string
        # for a number would otherwise fail deep in the trainer, after work was done.
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            kind = str(f.type)
            if v is None and kind.endswith("| None"):
                continue
            base = kind.split(" | ")[0]
            if base == "bool":
                ok = isinstance(v, (bool, np.bool_))
            elif base == "int":
                ok = isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_))
            elif base == "float":
                ok = isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))
                if ok and not math.isfinite(v):
                    raise InvalidInputError(f"{f.name} must be a finite number, got {v}")
            elif base == "str":
                ok = isinstance(v, str)
            else:  # list[str]
                ok = isinstance(v, list) and all(isinstance(x, str) for x in v)
            if not ok:
                raise InvalidInputError(f"{f.name} must be {kind}, got {v!r}")

    @property
    def steps_per_update(self) -> int:
        return self.num_envs * self.rollout

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AgentConfig:
        """Build from a stored dict; unknown keys are an error (they would be silently lost)."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise InvalidInputError(f"unknown config field(s): {', '.join(unknown)}")
        return cls(**d)

    def replace(self, **changes: Any) -> AgentConfig:
        return dataclasses.replace(self, **changes)


_TUNED: dict[str, Any] = {
    "mask_unavailable": True,
    "base_lr": 1e-3,
    "base_ent_coef": 0.03,
    "gae_lambda": 0.95,
}

DEFAULT_PRESET = "default"
"""The preset every command, stream and experiment uses when none is named."""

PRESETS: dict[str, dict[str, Any]] = {
    "default": dict(_TUNED),
    "tuned": dict(_TUNED),
    "thesis": {"base_shared_critic": True},
}
"""Named sets of config overrides; per env family, ``PRESET_ENV`` adds to them.

* ``default``: the best agent measured (docs/experiments.md, Table 2): ``tuned`` plus, on
  CraftWorld, the symmetric base network, self-imitation and the move-back mask. What a command
  with no ``--preset`` trains.
* ``tuned``: ours for the base network's rows - options outside their initiation sets masked, a
  faster and less random base network, GAE lambda 0.95 (the sweep behind it is in
  docs/experiments.md, "The tuned preset"). The shipped streams name it.
* ``thesis``: the thesis's hyperparameters exactly (the dataclass's defaults), including the base
  network sharing the high level's critic (Sec. 4.1): a reproduction and an ablation row.
"""

_TUNED_CRAFTWORLD: dict[str, Any] = {
    "mask_repeated_noop": True,
    "base_ent_coef_final": 0.0,
    "base_epochs": 2,
    "base_lr_final": 3e-4,
}

PRESET_ENV: dict[tuple[str, str], dict[str, Any]] = {
    ("tuned", "craftworld"): dict(_TUNED_CRAFTWORLD),
    ("tuned", "kitchen"): {"ent_coef": 0.01},
    ("default", "craftworld"): {
        **_TUNED_CRAFTWORLD,
        "base_symmetric": True,
        "base_sil": True,
        "mask_backtrack": True,
    },
    ("default", "kitchen"): {"ent_coef": 0.01},
}
"""Env-specific additions to a preset. CraftWorld: the base network never repeats an action
that left the observation unchanged (sound there, see ``adaptation.noop``), its entropy bonus
falls to 0 over the run, it makes two passes over each rollout (the second with PPO's clipped
surrogate) and its learning rate falls from 1e-3 to 3e-4 over the run. Kitchen: the thesis's
high-level entropy bonus of 0.5 keeps that policy near uniform, so ``tuned`` lowers it to 0.01
(CraftWorld's is already 0)."""


def preset(name: str, env: str = "craftworld") -> dict[str, Any]:
    """The overrides of a named preset for an env family (a copy), else an InvalidInputError
    naming the known presets."""
    if name not in PRESETS:
        raise InvalidInputError(f"unknown preset {name!r} (known: {', '.join(PRESETS)})")
    return {**PRESETS[name], **PRESET_ENV.get((name, env.lower()), {})}


def for_env(env: str, **overrides: Any) -> AgentConfig:
    """The thesis's defaults for an env family, with ``overrides`` applied."""
    key = env.lower()
    if key == "craftworld":
        base: dict[str, Any] = dict(env="craftworld")
    elif key == "kitchen":
        # The thesis's iTHOR settings: rollout 10, value coef 0.8, entropy coef 0.5.
        base = dict(
            env="kitchen",
            rollout=10,
            vf_coef=0.8,
            ent_coef=0.5,
            base_vf_coef=0.8,
            base_ent_coef=0.5,
            total_steps=1_500_000,
        )
    else:
        from optlib.envs.catalog import family

        # Any other family (a plugin) gets the thesis's defaults; unknown names fail here.
        base = dict(env=family(env).FAMILY)
    base.update(overrides)
    return AgentConfig(**base)


def validate_for_env(config: AgentConfig) -> None:
    """What the trainer would refuse about ``config`` once its envs are made (an unknown task,
    a gamma other than the env's, symmetries or move-backs the family lacks), checked now: a
    stream's later task or a worker process must not find it after work was done."""
    from optlib.core.errors import NotFoundError
    from optlib.envs.catalog import family, reverse_moves, symmetries

    api = family(config.env)
    if config.task not in api.task_names():
        raise NotFoundError(
            f"unknown {config.env} task {config.task!r} (known: {', '.join(api.task_names())})"
        )
    env = api.make_env(config.task)
    try:
        gamma = float(getattr(env.unwrapped, "gamma", 0.99))
    finally:
        env.close()
    if abs(gamma - config.gamma) > 1e-12:
        raise InvalidInputError(f"gamma {config.gamma} differs from the {config.env} env's {gamma}")
    if config.base and config.base_symmetric:
        symmetries(config.env)
    if config.base and config.mask_backtrack:
        reverse_moves(config.env)


def field_docs() -> dict[str, str]:
    """Field name -> its docstring (for the docs page and ``optlib train --help``)."""
    import ast
    import inspect

    src = inspect.getsource(AgentConfig)
    tree = ast.parse(src)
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


def config_table_markdown() -> str:
    """The config reference as a Markdown table (docs/adaptation.md embeds it; a test checks)."""
    defaults = AgentConfig()
    kitchen = for_env("kitchen")
    docs = field_docs()
    lines = [
        "| field | default (CraftWorld) | Kitchen | meaning |",
        "|---|---|---|---|",
    ]
    for f in dataclasses.fields(AgentConfig):
        a, b = getattr(defaults, f.name), getattr(kitchen, f.name)
        kb = "" if a == b else f"`{b!r}`"
        lines.append(f"| `{f.name}` | `{a!r}` | {kb} | {docs.get(f.name, '')} |")
    return "\n".join(lines)
