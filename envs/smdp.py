"""The SMDP layer: one decision = one option run to its end, or one primitive (the base slot).

``SMDPEnv`` wraps an optlib env (CraftWorld, Kitchen) and a list of K options. Its action space
is ``Discrete(K + A)`` when the base slot is on (actions ``0..K-1`` run an option, ``K + a``
plays primitive action ``a`` for the base network) and ``Discrete(K)`` without it.

Env protocol (what the wrapped ``env.unwrapped`` must provide besides ``reset``/``step``):

* ``state`` - the current state object (has ``.obs``); options read it;
* ``teleport(option) -> StepOutcome`` - teleport mode: do the option's subtask in one jump,
  advancing the episode clock by the primitive duration it stands for;
* ``wait() -> StepOutcome`` - spend one primitive step changing nothing (an option that cannot
  start costs this, so that a useless choice is never free);
* ``gamma`` - the discount used by the env's reward and by the SMDP.

The env counts its own time limit in primitive steps (it is not wrapped in ``TimeLimit``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import gymnasium as gym
import numpy as np

from optlib.core.errors import InvalidInputError
from optlib.core.text import safe_text
from optlib.envs.options import Option

Mode = Literal["teleport", "primitive"]


@dataclass
class StepOutcome:
    """The result of running something for ``duration`` primitive steps."""

    obs: np.ndarray
    reward: float
    """Undiscounted sum of the env's rewards over the steps."""
    discounted_reward: float
    """``sum_i gamma**i * r_i`` over the steps (what the SMDP learner sees)."""
    terminated: bool
    truncated: bool
    duration: int
    actions: list[int] = field(default_factory=list)
    """Primitive actions played (teleport: those it stands for, when known)."""
    observations: np.ndarray | None = None
    """Observation before each played action (primitive mode only), shape (duration, obs_dim)."""
    info: dict[str, Any] = field(default_factory=dict)
    probs: list[float] | None = None
    """The option's probability of each played action (primitive mode only; mu(a|s))."""


class SMDPEnv(gym.Env):
    """Options (and an optional base slot) over a primitive env, as a gymnasium env.

    ## Action Space
    ``Discrete(K + A)`` with the base slot (``0..K-1`` run option ``k`` to its end, ``K + a``
    plays primitive action ``a``), ``Discrete(K)`` without it.

    ## Observation Space
    The wrapped env's ``observation_space`` (checked at every reset and step).

    ## Rewards
    One decision's rewards discounted over its own length, ``sum_i gamma**i * r_i`` (the
    SMDP's); ``info["env_reward"]`` is their plain sum, ``info["discount"]`` ``gamma**d``.

    ## Starting State
    The wrapped env's ``reset``.

    ## Episode End
    The wrapped env's: a decision ends early where its episode terminates or truncates. An
    option that cannot start costs one primitive step of waiting (``wait``).

    ``info`` of every step holds ``duration``, ``discount`` (gamma**duration), ``env_reward``
    (undiscounted), ``choice`` (option name or ``"base"``), ``option_failed``, and in primitive
    mode ``trace_actions`` / ``trace_obs`` (the option's primitive actions and the observations
    they were played from, for off-policy learning of the base network).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        env: gym.Env,
        options: Sequence[Option],
        *,
        mode: Mode = "teleport",
        base: bool = True,
    ) -> None:
        if mode not in ("teleport", "primitive"):
            raise InvalidInputError(f"unknown option mode {mode!r} (teleport or primitive)")
        self.env = env
        self.options = list(options)
        self.mode = mode
        self.base = base
        self.n_options = len(self.options)
        self.n_primitive = int(env.action_space.n)
        n = self.n_options + (self.n_primitive if base else 0)
        if n == 0:
            raise InvalidInputError("an SMDP needs at least one option or the base slot")
        self.action_space = gym.spaces.Discrete(n)
        self.observation_space = env.observation_space
        self._obs_shape = env.observation_space.shape
        self.gamma = float(getattr(env.unwrapped, "gamma", 0.99))

    @property
    def state(self) -> Any:
        return self.env.unwrapped.state

    def option_mask(self) -> np.ndarray:
        """``available`` of each option in the current state (bool, shape ``(K,)``)."""
        state = self.state
        return np.array([o.available(state) for o in self.options], dtype=bool)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        return self._checked(obs, "reset"), info

    def step(self, action: int):
        action = int(action)
        if not 0 <= action < self.action_space.n:
            raise InvalidInputError(f"SMDP action {action} out of range [0, {self.action_space.n})")
        if action < self.n_options:
            option = self.options[action]
            out, failed = self._run_option(option)
            choice = option.name
        else:
            out = self._primitive(action - self.n_options)
            failed, choice = False, "base"
        info = dict(out.info)
        info.update(
            duration=out.duration,
            discount=self.gamma**out.duration,
            env_reward=out.reward,
            choice=choice,
            option_failed=failed,
        )
        if self.mode == "primitive" and action < self.n_options:
            info["trace_actions"] = out.actions
            info["trace_obs"] = out.observations
            info["trace_probs"] = out.probs
        obs = self._checked(out.obs, "step")
        return obs, out.discounted_reward, out.terminated, out.truncated, info

    def _checked(self, obs: Any, call: str) -> Any:
        """``obs`` if it has the observation space's shape. A plugin env whose observation
        changes size mid-run would otherwise fail deep in the collector's buffers."""
        shape = getattr(obs, "shape", None)  # an array's own: np.shape costs 4 % of a step
        if shape != self._obs_shape and np.shape(obs) != self._obs_shape:
            cls = type(self.env.unwrapped)
            name = f"{cls.__module__}.{cls.__name__}"
            raise InvalidInputError(
                f"{name}.{call}() gave an observation of shape {np.shape(obs)}, not its "
                f"observation_space's {self.observation_space.shape}"
            )
        return obs

    # -- execution -------------------------------------------------------------------------
    def _primitive(self, a: int) -> StepOutcome:
        before = self.state.obs
        obs, r, term, trunc, info = self.env.step(a)
        return StepOutcome(obs, float(r), float(r), term, trunc, 1, [a], before[None], info)

    def _run_option(self, option: Option) -> tuple[StepOutcome, bool]:
        inner = self.env.unwrapped
        if not option.can_start(self.state):
            return self._outcome(inner.wait(), None), True
        # Learned (neural) options cannot be teleported: they always play primitive actions.
        if self.mode == "teleport" and getattr(option, "teleportable", True):
            return self._outcome(inner.teleport(option), option), False
        return self.run_primitive(option), False

    def _outcome(self, out: Any, option: Option | None) -> StepOutcome:
        """``out`` (of ``teleport(option)``, or of ``wait()`` where ``option`` is None) if it is
        a sound :class:`StepOutcome`. A plugin env's teleport or wait that returns a duration of
        0 or a NaN reward would otherwise corrupt the returns silently."""
        if not isinstance(out, StepOutcome):
            raise InvalidInputError(
                f"{self._call(option)} gave {type(out).__name__}, not a StepOutcome"
            )
        d = out.duration
        if isinstance(d, bool) or not isinstance(d, int | np.integer) or d < 1:
            raise InvalidInputError(
                f"{self._call(option)} gave duration {safe_text(repr(d))[:30]}, not a whole "
                "number of primitive steps >= 1"
            )
        for field_name in ("reward", "discounted_reward"):
            value = getattr(out, field_name)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float | np.integer | np.floating)
                or not math.isfinite(value)
            ):
                raise InvalidInputError(
                    f"{self._call(option)} gave {field_name} {safe_text(repr(value))[:30]}, "
                    "not a finite number"
                )
        return out

    def _call(self, option: Option | None) -> str:
        """The env call an outcome came from, for an error line (built only on failure)."""
        cls = type(self.env.unwrapped)
        call = "wait()" if option is None else f"teleport({getattr(option, 'name', option)!r})"
        return f"{cls.__module__}.{cls.__name__}.{call}"

    def run_primitive(self, option: Option) -> StepOutcome:
        """Play the option (``option.act``: each action and its probability) one primitive
        action at a time until it stops."""
        actions: list[int] = []
        probs: list[float] = []
        observations: list[np.ndarray] = []
        total = disc = 0.0
        term = trunc = False
        obs, info = self.state.obs, {}
        for i in range(option.max_steps):
            a, mu = option.act(self.state)
            # a plugin's option bug, named before env.step: not an action (None, 2.7, "flip")
            # or outside the env's (int() would have truncated 2.7 to 2 silently)
            if isinstance(a, bool) or not isinstance(a, int | np.integer):
                raise InvalidInputError(
                    f"option {getattr(option, 'name', option)!r} chose {safe_text(repr(a))[:30]}"
                    ", not an integer action"
                )
            a = int(a)
            if not 0 <= a < self.n_primitive:
                raise InvalidInputError(
                    f"option {getattr(option, 'name', option)!r} chose primitive action {a}, "
                    f"outside the env's {self.n_primitive} actions"
                )
            observations.append(self.state.obs)
            obs, r, term, trunc, info = self.env.step(a)
            actions.append(a)
            probs.append(float(mu))
            total += float(r)
            disc += self.gamma**i * float(r)
            if term or trunc or option.should_stop(self.state):
                break
        obs_arr = np.stack(observations) if observations else None
        return StepOutcome(
            obs, total, disc, term, trunc, len(actions), actions, obs_arr, info, probs
        )
