"""The agent's opt-in extensions beyond the thesis: one small dataclass each, nested in
``AgentConfig`` under its own name (``sil``, ``masks``, ``symmetric``, ``offpolicy``,
``schedule``, ``passes``).

Each holds its fields with a docstring per field, checks their types and ranges
(``validate``) and, in ``check``, the rules it has with the rest of the config (what it needs
of the agent); ``check_env`` is what the env family must offer it. Every default leaves the
extension off, so ``AgentConfig()`` is the thesis's agent.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from optlib.core.errors import InvalidInputError

if TYPE_CHECKING:
    from optlib.adaptation.config import AgentConfig


def check_types(obj: Any, prefix: str = "") -> None:
    """Refuse a field of the dataclass ``obj`` whose value is not of its declared type (the
    message names it as ``prefix + name``): from a stream file's ``config`` table or a stored
    dict any value can arrive, and a string for a number would otherwise fail deep in the
    trainer, after work was done. NaN and infinities are refused too."""
    for f in dataclasses.fields(obj):
        kind = str(f.type)
        base = kind.split(" | ")[0]
        if base[:1].isupper():  # a nested section: it checks itself
            continue
        v = getattr(obj, f.name)
        if v is None and kind.endswith("| None"):
            continue
        if base == "bool":
            ok = isinstance(v, (bool, np.bool_))
        elif base == "int":
            ok = isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_))
        elif base == "float":
            ok = isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))
            if ok and not math.isfinite(v):
                raise InvalidInputError(f"{prefix}{f.name} must be a finite number, got {v}")
        elif base == "str":
            ok = isinstance(v, str)
        else:  # list[str]
            ok = isinstance(v, list) and all(isinstance(x, str) for x in v)
        if not ok:
            raise InvalidInputError(f"{prefix}{f.name} must be {kind}, got {v!r}")


def check_ranges(
    obj: Any,
    prefix: str = "",
    ints: dict[str, tuple[int, int]] | None = None,
    positive: tuple[str, ...] = (),
    non_negative: tuple[str, ...] = (),
    unit: tuple[str, ...] = (),
) -> None:
    """Refuse a field of ``obj`` outside its range: ``ints`` name -> (lo, hi) both included,
    ``positive`` > 0, ``non_negative`` >= 0, ``unit`` in [0, 1] (None passes the float ones)."""
    for name, (lo, hi) in (ints or {}).items():
        v = getattr(obj, name)
        if not lo <= v <= hi:
            raise InvalidInputError(f"{prefix}{name} must be in [{lo}, {hi}], got {v}")
    for name in unit:
        v = getattr(obj, name)
        if v is not None and not 0.0 <= v <= 1.0:
            raise InvalidInputError(f"{prefix}{name} must be in [0, 1], got {v}")
    for name in positive:
        v = getattr(obj, name)
        if v is not None and not v > 0:
            raise InvalidInputError(f"{prefix}{name} must be positive, got {v}")
    for name in non_negative:
        v = getattr(obj, name)
        if v is not None and not v >= 0:
            raise InvalidInputError(f"{prefix}{name} must be >= 0, got {v}")


def _check_own_critic(config: AgentConfig) -> None:
    if config.base_shared_critic and config.base:
        raise InvalidInputError(
            "base_shared_critic cannot be combined with base_sil or offpolicy (they train "
            "the base network's own critic)"
        )


@dataclass
class SILConfig:
    """Self-imitation for the base network (Oh et al. 2018; ``adaptation.sil``): after each
    update, ``updates`` more steps on a replay of its own decisions from terminated episodes,
    imitating those whose actual return beat the current value ``(R - V(s))+`` (with
    ``shaping``, V = V_high + V_base). Without the base network it does nothing."""

    enabled: bool = False
    """Turn self-imitation on (not with the thesis's base reward rule or the batched flat
    agent, nor with ``base_shared_critic``: it trains the base network's own critic)."""
    capacity: int = 10_000
    """Base decisions the self-imitation replay keeps (the oldest go first)."""
    batch: int = 32
    """Replay samples per self-imitation step."""
    updates: int = 1
    """Self-imitation steps after each update."""
    vf_coef: float = 0.01
    """Weight of the self-imitation value loss ``(R - V)+^2 / 2`` (the paper's 0.01)."""

    def validate(self, prefix: str = "sil.") -> None:
        check_types(self, prefix)
        ints = {"capacity": (1, 10_000_000), "batch": (1, 100_000), "updates": (1, 100)}
        check_ranges(self, prefix, ints, non_negative=("vf_coef",))

    def check(self, config: AgentConfig) -> None:
        if self.enabled and config.base and config.base_reward == "thesis":
            raise InvalidInputError(
                "base_sil (self-imitation, on in the default agent) needs base_reward shaping "
                "or true, not thesis: turn it off (--set base_sil=false) or use --preset thesis"
            )
        if self.enabled:
            _check_own_critic(config)


@dataclass
class MaskConfig:
    """Rules that mask choices out of a policy, so that a memoryless policy cannot idle or loop
    on pointless ones. All off by default: the thesis's agent chooses freely."""

    unavailable: bool = False
    """Mask the options that are not available in the state (their initiation sets,
    ``Option.available``: e.g. ``get_wood`` while wood is held) out of the high-level policy.
    Only with the base network: without it, a task the options cannot solve would leave only
    harmful choices (extra pick-ups) unmasked."""
    bootstrap: bool = False
    """With the shaping reward: weight the base network's bootstrap at the rollout's end by the
    high-level policy it chooses with, masked where ``unavailable`` is on (CraftWorld's default
    preset; without ``unavailable`` the two rules are one). Off: the unmasked softmax, which late in training gives the base 0.86-0.88
    less probability there than the masked one (``experiments/bootstrap_terms.py``)."""
    repeated_noop: bool = False
    """Mask the base network's last primitive action while it has left the observation
    unchanged (a blocked move, a USE on nothing), so a memoryless policy cannot loop on it
    (``adaptation.noop``; sound where repeating such an action is sure to do nothing again,
    as in CraftWorld). Annexed options keep the rule."""
    backtrack: bool = False
    """Mask, after a move of the base network that changed the observation, the move straight
    back for the next decision (``adaptation.noop``; the env family's ``reverse_moves``, so
    CraftWorld only): a shortest path never steps straight back there, and a memoryless policy
    loses its commonest loop. Annexed options keep the rule."""
    revisit: int = 0
    """Mask, during a run of base decisions, a move into any of the last ``revisit`` cells the
    agent stood on (0: off; ``adaptation.noop``; the env family's ``move_offsets``, so CraftWorld
    only): a shortest path never enters a cell twice, and the cycles round an obstacle go. In a
    dead end the rule is lifted until a new cell is reached."""
    tried: bool = False
    """Mask every move of the base network that has left the observation unchanged since it
    last changed, not only the last action (``adaptation.noop``; the env family's
    ``move_offsets``, so CraftWorld only): two blocked moves in turn can no longer alternate for
    the rest of an episode. A USE on nothing stays masked until the next move (a blocked move
    turns the agent). Annexed options keep the rule."""
    tried_after: float = 0.0
    """With ``tried``: the share of the run's steps (0-1) before the rule applies in training
    (0: from the start). A masked blocked move is an action the policy never tries, so an early
    rule can cut the exploration a young policy still needs; evaluation and annexed options
    apply the rule whenever ``tried`` is on."""

    @property
    def base_actions(self) -> bool:
        """Whether a rule masks the base network's primitive actions."""
        return self.repeated_noop or self.backtrack or self.revisit > 0 or self.tried

    def validate(self, prefix: str = "masks.") -> None:
        check_types(self, prefix)
        check_ranges(self, prefix, {"revisit": (0, 10_000)}, unit=("tried_after",))

    def check(self, config: AgentConfig) -> None:
        pass

    def check_env(self, config: AgentConfig) -> None:
        from optlib.envs.catalog import move_offsets, reverse_moves

        if config.base and self.backtrack:
            reverse_moves(config.env)
        if config.base and self.revisit:
            move_offsets(config.env)


@dataclass
class SymmetricConfig:
    """The base network's actor and critic (and optionally the high level's) made equivariant
    under the env's symmetries (``networks.SymmetricMLP``)."""

    enabled: bool = False
    """Turn it on (CraftWorld: the grid's 8 reflections and rotations): every sample teaches
    all eight views at once, at 8x the base network's compute. Envs without symmetries (the
    Kitchen) refuse it."""
    high: bool = False
    """The high level's actor and critic too (an option is the same choice in every view, so
    their outputs are invariant). Off: on bridge's base row it stops the high level dithering
    between the base network and ``get_wood`` at the start, not the base network's longer
    routes; the plank base rows score lower with it; 14-20 % more time (docs/experiments.md,
    "Bridge's R_av")."""

    def validate(self, prefix: str = "symmetric.") -> None:
        check_types(self, prefix)

    def check(self, config: AgentConfig) -> None:
        pass

    def check_env(self, config: AgentConfig) -> None:
        from optlib.envs.catalog import symmetries

        if (config.base and self.enabled) or self.high:
            symmetries(config.env)


@dataclass
class FactoredConfig:
    """The base network's first layer factored over the observation's slots
    (``networks.factor``): each slot's one-hot kind goes through an embedding that every slot
    of its group shares, and a layer mixes the slots' embeddings."""

    enabled: bool = False
    """Turn it on (CraftWorld: 25 local cells and 25 pooled blocks over 41 kinds): what a kind
    means is then learnt once for every position, instead of one weight per (position, kind).
    Envs whose observation has no slots (the family's ``obs_slots``) refuse it."""
    width: int = 16
    """Width of each group's kind embedding."""

    def validate(self, prefix: str = "factored.") -> None:
        check_types(self, prefix)
        check_ranges(self, prefix, {"width": (1, 1_024)})

    def check(self, config: AgentConfig) -> None:
        pass

    def check_env(self, config: AgentConfig) -> None:
        from optlib.envs.catalog import obs_slots

        if config.base and self.enabled:
            obs_slots(config.env)


@dataclass
class OffPolicyConfig:
    """Intra-option off-policy learning of the base network from the options' primitive
    actions (``adaptation.offpolicy``), weighted by truncated importance ratios."""

    enabled: bool = False
    """Turn it on (needs ``mode="primitive"``, whose options leave action traces, and the base
    network)."""
    coef: float = 1.0
    """Weight of the off-policy base loss relative to the on-policy one."""
    rho_bar: float = 1.0
    """Truncation of the importance ratios pi_base(a|s) / mu(a|s) (V-trace's rho-bar)."""

    def validate(self, prefix: str = "offpolicy.") -> None:
        check_types(self, prefix)
        check_ranges(self, prefix, positive=("rho_bar",), non_negative=("coef",))

    def check(self, config: AgentConfig) -> None:
        if self.enabled and config.mode != "primitive":
            raise InvalidInputError("offpolicy learning needs mode='primitive' (option traces)")
        if self.enabled and not config.base:
            raise InvalidInputError("offpolicy learning needs the base network (base=True)")
        if self.enabled:
            _check_own_critic(config)


@dataclass
class ScheduleConfig:
    """Linear schedules of the base network over ``run.total_steps``; None keeps a value
    constant."""

    base_lr_final: float | None = None
    """If set, the base network's learning rate falls linearly from ``base_lr`` to this value
    (smaller late updates)."""
    base_ent_coef_final: float | None = None
    """If set, the base entropy bonus falls linearly from ``base_ent_coef`` to this value (less
    random wandering once the subtask is learnt)."""

    def validate(self, prefix: str = "schedule.") -> None:
        check_types(self, prefix)
        check_ranges(self, prefix, non_negative=("base_lr_final", "base_ent_coef_final"))

    def check(self, config: AgentConfig) -> None:
        pass


@dataclass
class PassesConfig:
    """More than one pass over each rollout's base-network steps: PPO's clipped surrogate on
    the later passes, re-using each sample."""

    epochs: int = 1
    """Passes over each rollout's base-network steps (1: A2C, the thesis)."""
    clip: float = 0.2
    """PPO clip range of the later passes (``epochs > 1``)."""

    def validate(self, prefix: str = "passes.") -> None:
        check_types(self, prefix)
        check_ranges(self, prefix, {"epochs": (1, 100)})
        if not 0.0 < self.clip < 1.0:
            raise InvalidInputError(f"{prefix}clip must be in (0, 1), got {self.clip}")

    def check(self, config: AgentConfig) -> None:
        pass
