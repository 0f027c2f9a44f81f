"""Neural options: a packaged base network that runs wherever a pre-encoded option does.

A :class:`NeuralOption` is the policy network that adaptation trained (an ``in x 64 x 64 x A``
tanh MLP over the observation), behind the observation abstraction it was packaged with, plus the
initiation and termination conditions that annexation learned (:mod:`optlib.annexation.segments`)
and a duration cap. It only reads ``state.obs``, so it runs in any world of its env family.

It has no teleport: the env cannot jump through a learned behaviour, so the SMDP layer runs it one
primitive action at a time (:meth:`optlib.envs.smdp.SMDPEnv.run_primitive`) in both modes; its
duration is the primitive steps it really took.

:func:`load_option` is the one door from a library record to something runnable: the env's own
pre-encoded option for kinds ``scripted`` / ``teleport``, a :class:`NeuralOption` for ``neural``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from optlib.adaptation.conditions import Condition
from optlib.adaptation.option_metadata import check_metadata
from optlib.core.errors import IntegrityError, InvalidInputError
from optlib.envs.options import Option

ACTOR_PREFIX = "actor."
"""Weights of a neural option are stored as ``actor.<state-dict key>`` (``actor.net.0.weight``)."""


class Abstraction:
    """The observation transform an option carries, by name + params (``none`` = identity).

    A thin wrapper of :mod:`optlib.envs.abstraction`: float32 in and out, single observations
    and batches alike, and the names of the abstracted features.
    """

    def __init__(self, name: str = "none", params: Mapping[str, Any] | None = None) -> None:
        from optlib.envs.abstraction import from_spec

        self._impl = from_spec(name or "none", dict(params or {}))
        self.name, self.params = self._impl.to_spec()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(self._impl(np.asarray(obs, dtype=np.float32)), dtype=np.float32)

    def feature_names(self, names: list[str]) -> list[str]:
        """Names of the abstracted features, given the raw ones."""
        fn = getattr(self._impl, "feature_names", None)
        return list(fn(list(names))) if callable(fn) else list(names)

    def to_spec(self) -> tuple[str, dict[str, Any]]:
        return self.name, dict(self.params)


def _symmetries(
    name: str, family_name: str, in_dim: int, abstraction: Abstraction
) -> tuple[np.ndarray, np.ndarray]:
    """The (observation, action) permutations of ``family_name``, checked against the option."""
    from optlib.envs.catalog import symmetries

    if abstraction.name != "none":
        raise InvalidInputError(
            f"option {name!r}: symmetries permute the raw observation, not the "
            f"{abstraction.name!r} abstraction"
        )
    obs_perms, act_perms = symmetries(family_name)
    if obs_perms.shape[1] != in_dim:
        raise InvalidInputError(
            f"option {name!r}: symmetries permute {obs_perms.shape[1]} values, its network reads "
            f"{in_dim}"
        )
    return obs_perms, act_perms


def _linear_layers(weights: Mapping[str, np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
    """The Linear layers of an MLP state dict, in order (``net.0``, ``net.2``, ``net.4``)."""
    stems = sorted(
        {k[: -len(".weight")] for k in weights if k.endswith(".weight")},
        key=lambda s: [int(p) if p.isdigit() else p for p in s.split(".")],
    )
    layers = []
    for s in stems:
        w = np.asarray(weights[f"{s}.weight"], dtype=np.float32)
        b = np.asarray(weights.get(f"{s}.bias", np.zeros(w.shape[0])), dtype=np.float32)
        if w.ndim != 2 or b.shape != (w.shape[0],):
            raise IntegrityError(f"actor layer {s!r}: weight {w.shape} / bias {b.shape} mismatch")
        layers.append((w, b))
    if not layers:
        raise IntegrityError("actor weights hold no linear layer")
    for (w1, _), (w2, _) in zip(layers, layers[1:], strict=False):
        if w2.shape[1] != w1.shape[0]:
            raise IntegrityError(f"actor layers do not chain: {w1.shape} then {w2.shape}")
    return layers


class NeuralOption(Option):
    """A learned option: an MLP policy over the abstracted observation, learned conditions.

    ``greedy`` picks the most likely action; otherwise actions are sampled from the policy with
    the option's own generator (seeded, so the same seed gives the same behaviour).
    """

    kind = "neural"
    teleportable = False
    """The SMDP layer runs this option primitive by primitive even in teleport mode."""

    def __init__(
        self,
        name: str,
        actor: Mapping[str, np.ndarray],
        *,
        initiation: Condition,
        termination: Condition,
        abstraction: Abstraction | None = None,
        max_steps: int = 50,
        greedy: bool = False,
        seed: int = 0,
        lift: Mapping[str, Any] | None = None,
        temperature: float = 1.0,
        mask_repeated_noop: bool = False,
        symmetries: str | None = None,
        back_moves: Sequence[int] | None = None,
        move_offsets: Sequence[Sequence[int]] | None = None,
        revisit: int = 0,
        mask_tried: bool = False,
    ) -> None:
        self.name = name
        self.actor_state = {k: np.asarray(v, dtype=np.float32) for k, v in actor.items()}
        self.layers = _linear_layers(self.actor_state)
        self.abstraction = abstraction or Abstraction()
        self.initiation = initiation
        self.termination = termination
        self.max_steps = int(max_steps)
        if self.max_steps <= 0:
            raise InvalidInputError(f"option {name!r}: max_steps must be positive")
        self.greedy = bool(greedy)
        self.n_actions = int(self.layers[-1][0].shape[0])
        self.in_dim = int(self.layers[0][0].shape[1])
        self.lift = dict(lift) if lift else None
        self.temperature = float(temperature)
        if not self.temperature > 0:
            raise InvalidInputError(f"option {name!r}: temperature must be positive")
        self._anchor: int | None = None
        self.mask_repeated_noop = bool(mask_repeated_noop)
        """Never repeat an action that left the observation unchanged (``adaptation.noop``):
        the rule the base network was trained with."""
        self.back_moves = None if back_moves is None else [int(b) for b in back_moves]
        """After a move that changed the observation, leave out the move back (``back_moves[a]``,
        ``mask_backtrack``): the other rule the base network may have been trained with."""
        self.move_offsets = (
            None if move_offsets is None else [[int(v) for v in row] for row in move_offsets]
        )
        self.revisit = int(revisit)
        """With ``move_offsets``: leave out a move into the run's last ``revisit`` cells
        (``mask_revisit``, ``adaptation.noop``): the third rule the base may have trained with."""
        self.mask_tried = bool(mask_tried)
        """With ``move_offsets``: leave out every move that left the observation unchanged
        since it last changed, and a USE on nothing until the next move (``mask_tried``,
        ``adaptation.noop``): the fourth."""
        self._trail: Any = None  # the revisit rule's memory of this run (adaptation.noop)
        self._pending = False  # the last action is not in the trail yet
        self._last: tuple[np.ndarray, int] | None = None
        self.symmetries = symmetries
        """Env family whose symmetries the policy averages over (a network trained with
        ``base_symmetric``, ``adaptation.networks.SymmetricMLP``); None: a plain MLP."""
        self._perms: tuple[np.ndarray, np.ndarray] | None = None
        w_in, b_in = self.layers[0]
        self._w_in = np.ascontiguousarray(w_in.T)  # [in, hidden]
        self._b_in = b_in
        self._views = 1
        self._act_index: np.ndarray | None = None
        if symmetries:
            self._perms = _symmetries(name, symmetries, self.in_dim, self.abstraction)
            obs_perms, act_perms = self._perms
            # view g reads x[obs_perms[g]], so its first layer is x times the weight with its
            # input rows permuted by the inverse permutation: all views side by side, [in, G*H]
            inv = np.argsort(obs_perms, axis=1)
            self._w_in = np.ascontiguousarray(self._w_in[inv].transpose(1, 0, 2))
            self._w_in = self._w_in.reshape(self.in_dim, -1)
            self._views = len(obs_perms)
            self._b_in = np.tile(b_in, self._views)
            # view g's logit of action a sits at g * A + act_perms[g, a] of a row's G * A logits
            self._act_index = (np.arange(self._views)[:, None] * self.n_actions + act_perms).ravel()
        self.seed(seed)

    def seed(self, seed: int) -> None:
        """Reset the option's action-sampling generator."""
        self._rng = np.random.default_rng(seed)

    def layers_state(self) -> dict[str, np.ndarray]:
        """The actor's state dict (what the library stores under ``actor.*``)."""
        return dict(self.actor_state)

    # -- the network ------------------------------------------------------------------------
    def observe(self, state: Any) -> np.ndarray:
        """The abstracted observation of ``state`` (what the network and conditions read)."""
        x = self.abstraction(np.asarray(state.obs, dtype=np.float32))
        if x.shape[-1] != self.in_dim:
            raise InvalidInputError(
                f"option {self.name!r} expects {self.in_dim} observation values, got {x.shape[-1]}"
            )
        return x

    def _first_layer(self, rows: np.ndarray) -> np.ndarray:
        """The first layer's pre-activations of ``rows [B, in]`` over the inputs they touch:
        ``[B, hidden]``, or ``[B * G, hidden]`` (row-major, then view) with symmetries.

        Why: observations are sparse (a CraftWorld one is ~40 ones in 2,091 values), and zero
        inputs add exactly nothing, so the product over the touched columns is the same function
        at a fraction of the work (as ``adaptation.networks.first_layer`` in training).
        """
        cols = np.flatnonzero(rows.any(axis=0))
        h = rows[:, cols] @ self._w_in[cols] + self._b_in  # [B, G * hidden]
        return h.reshape(len(rows) * self._views, -1)

    def _mlp(self, rows: np.ndarray) -> np.ndarray:
        h = self._first_layer(rows)
        for w, b in self.layers[1:]:
            h = np.tanh(h) @ w.T + b
        return h

    def logits(self, x: np.ndarray) -> np.ndarray:
        """Policy logits for one abstracted observation or a batch (averaged over the
        symmetric views, as ``SymmetricMLP``, where the option has ``symmetries``)."""
        h = np.asarray(x, dtype=np.float32)
        rows = h.reshape(-1, h.shape[-1])
        out = self._mlp(rows)
        if self._act_index is not None:
            B, G = len(rows), self._views
            out = out.reshape(B, -1)[:, self._act_index].reshape(B, G, -1).mean(axis=1)
        return out.reshape(*h.shape[:-1], -1)

    def probs(self, x: np.ndarray) -> np.ndarray:
        """The action distribution it samples from: softmax(logits / temperature)."""
        z = self.logits(x) / self.temperature
        top = z.max(axis=-1, keepdims=True)
        if not np.isfinite(top).all():  # NaN and +inf reach the max: finite weights can still
            raise InvalidInputError(  # overflow float32 on the way
                f"option {self.name!r} gives logits that are not finite numbers (its weights "
                "overflow float32): it cannot act"
            )
        z = z - top
        e = np.exp(z)
        return e / e.sum(axis=-1, keepdims=True)

    # -- conditions -------------------------------------------------------------------------
    def held_row(self, raw: np.ndarray) -> int:
        """Row of the object held in the raw observation (-1: nothing held, or no lift)."""
        if not self.lift:
            return -1
        m = np.asarray(raw).reshape(int(self.lift["rows"]), int(self.lift["cols"]))
        rows = np.flatnonzero(m[:, int(self.lift["picked"])] > 0.5)
        return int(rows[0]) if len(rows) else -1

    def features(self, state: Any, anchor: int | None = None) -> np.ndarray:
        """What the conditions read: the abstracted observation, plus - for a lifted option -
        the raw row of the object held when it started (``anchor``; default: held now).

        The held-object abstraction erases which object is held, so "the held object ends on
        the countertop" cannot be said over it; the lifted row says it for whatever object the
        option was started with (a Bottle in training, a Mug later).
        """
        raw = np.asarray(state.obs, dtype=np.float32)
        x = self.observe(state)
        if not self.lift:
            return x
        h = self.held_row(raw) if anchor is None else anchor
        cols = int(self.lift["cols"])
        row = raw.reshape(-1, cols)[h] if h >= 0 else np.zeros(cols, np.float32)
        return np.concatenate([x, row])

    # -- the option interface ---------------------------------------------------------------
    def can_start(self, state: Any) -> bool:
        f = self.features(state)
        ok = self.initiation.holds(f) and not self.termination.holds(f)
        if ok:  # remember what it started with (the lifted conditions refer to it)
            self._anchor = self.held_row(np.asarray(state.obs)) if self.lift else None
            if self.back_moves is not None or self.revisit or self.mask_tried:
                self._last = None  # nothing to take back yet
            if self.revisit or self.mask_tried:
                from optlib.adaptation.noop import RepeatedNoop

                self._trail = RepeatedNoop(
                    1,
                    self.n_actions,
                    noop=False,
                    offsets=self.move_offsets,
                    revisit=self.revisit,
                    tried=self.mask_tried,
                )
                self._pending = False
        return ok

    def _masked(self, state: Any) -> np.ndarray:
        """The action distribution in ``state`` with the trained-with rules applied."""
        from optlib.adaptation.noop import mask_probs

        p = mask_probs(self.probs(self.observe(state)), self._blocked(state))
        if self._trail is None:
            return p
        if self._pending and self._last is not None:  # fold the last step in, once
            before, a = self._last
            now = np.asarray(state.obs)
            self._trail.update(np.array([a]), before[None], now[None], np.array([False]))
            self._pending = False
        q = np.where(self._trail.masks()[0], p, 0.0)
        total = q.sum()
        return q / total if total > 0 else p

    def _blocked(self, state: Any) -> int:
        """The action to leave out now: the last one, if the observation is still the one it
        was played from (-1: none)."""
        if self._last is None:
            return -1
        obs, a = self._last
        if np.array_equal(np.asarray(state.obs), obs):
            return a if self.mask_repeated_noop else -1
        return -1 if self.back_moves is None else self.back_moves[a]

    def policy(self, state: Any) -> int:
        return self.act(state)[0]

    def act(self, state: Any) -> tuple[int, float]:
        p = self._masked(state)
        a = int(np.argmax(p)) if self.greedy else int(self._rng.choice(self.n_actions, p=p))
        if self.mask_repeated_noop or self.back_moves is not None or self._trail is not None:
            self._last = (np.array(state.obs, copy=True), a)
            self._pending = self._trail is not None
        return a, 1.0 if self.greedy else float(p[a])

    def should_stop(self, state: Any) -> bool:
        return self.termination.holds(self.features(state, self._anchor))

    def action_probs(self, state: Any, n_actions: int) -> np.ndarray:
        p = self._masked(state).astype(np.float32)
        if n_actions != self.n_actions:
            raise InvalidInputError(
                f"option {self.name!r} has {self.n_actions} actions, asked for {n_actions}"
            )
        if self.greedy:
            q = np.zeros_like(p)
            q[int(np.argmax(p))] = 1.0
            return q
        return p

    # -- the library ------------------------------------------------------------------------
    @classmethod
    def from_record(
        cls,
        record: Any,
        weights: Mapping[str, np.ndarray],
        *,
        greedy: bool | None = None,
        seed: int = 0,
    ) -> NeuralOption:
        """Build from a library record (``name``, ``abstraction``, ``initiation``...) + weights."""
        rec = _as_dict(record)
        actor = {
            k[len(ACTOR_PREFIX) :]: v for k, v in weights.items() if k.startswith(ACTOR_PREFIX)
        }
        if not actor:
            raise IntegrityError(f"option {rec.get('name')!r}: weights hold no 'actor.*' tensors")
        meta = rec.get("metadata") or {}
        layers = _linear_layers(actor)
        check_metadata(str(rec.get("name")), meta, int(layers[-1][0].shape[0]))
        params = rec.get("abstraction_params") or {}
        abstraction = Abstraction(rec.get("abstraction") or "none", params)
        in_dim = layers[0][0].shape[1]
        lift = meta.get("lift") or None
        cond_dim = in_dim + (int(lift["cols"]) if lift else 0)
        opt = cls(
            str(rec["name"]),
            actor,
            initiation=Condition.from_spec(rec.get("initiation") or {}, obs_dim=cond_dim),
            termination=Condition.from_spec(rec.get("termination") or {}, obs_dim=cond_dim),
            abstraction=abstraction,
            max_steps=int(meta.get("max_steps", 50)),
            greedy=bool(meta.get("greedy", False)) if greedy is None else greedy,
            seed=seed,
            lift=lift,
            temperature=float(meta.get("temperature", 1.0)),
            mask_repeated_noop=bool(meta.get("mask_repeated_noop", False)),
            back_moves=meta.get("back_moves"),
            move_offsets=meta.get("move_offsets"),
            revisit=int(meta.get("revisit", 0)),
            mask_tried=bool(meta.get("mask_tried", False)),
            symmetries=(meta.get("architecture") or {}).get("symmetries"),
        )
        opt.version = rec.get("version")  # type: ignore[attr-defined]
        return opt


def _as_dict(record: Any) -> dict[str, Any]:
    if isinstance(record, Mapping):
        return dict(record)
    if hasattr(record, "to_dict"):
        return dict(record.to_dict())
    if hasattr(record, "__dataclass_fields__"):
        import dataclasses

        return dataclasses.asdict(record)
    return dict(vars(record))


def load_option(lib: Any, ref: str, *, greedy: bool | None = None, seed: int = 0) -> Option:
    """A runnable :class:`Option` for library option ``ref`` (``name``, ``name@3``, ``name@alias``).

    Kinds ``scripted`` and ``teleport`` are the env's pre-encoded options (built by
    ``family(env).make_option``); kind ``neural`` is a :class:`NeuralOption` from the stored
    weights, abstraction and conditions.
    """
    from optlib.envs.catalog import family

    rec = _as_dict(lib.get(ref))
    kind = rec.get("kind")
    if kind == "neural":
        return NeuralOption.from_record(rec, lib.weights(ref), greedy=greedy, seed=seed)
    if kind in ("scripted", "teleport"):
        return family(rec["env"]).make_option(rec["name"])
    raise InvalidInputError(f"option {ref!r} has unknown kind {kind!r}")
