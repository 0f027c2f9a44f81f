"""Learning an option's initiation and termination from the base network's recorded segments.

A *segment* is a maximal run of decisions in which the high-level policy handed control to the
base network (adaptation records them in an evaluation pass: observation at the start and at the
end, and the length). What the base network did in a segment is read off the observations as a
STRIPS-style *effect*: the persistent features (CraftWorld's inventory bits, the Kitchen's object
attributes and containment) that changed between start and end. Positional features (the view
windows, visibility, angles) change with every move and are never effects.

* The **effect** of a group of segments is the set of feature changes shared by (nearly) all of
  them, e.g. ``inventory.plank 0 -> 1``.
* The **termination** condition is the effect reached: its added features hold (or, for a pure
  removal, the removed ones are gone).
* The **initiation** condition is the effect's precondition: at the start the removed features
  are present (what the subtask consumes) and the added ones are absent (not yet done).

When one base network covered two subtasks (two missing options), its segments fall into groups
with different effects; :func:`learn_subtasks` splits them greedily, one group per effect, and
refuses (:class:`SplitError`) when no effect is shared by enough segments. Both conditions are
evaluated as classifiers on held-out segments (starts vs ends) so that a spec's quality is stated,
not assumed.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from optlib.adaptation.conditions import Condition, Literal
from optlib.core.errors import InvalidInputError, OptlibError

SLUG_PREFIXES = ("make_", "clear_")
"""How every default option name begins (:meth:`Subtask.slug`: a feature added, or cleared):
a stream can tell up front that a name without them is never annexed unnamed."""


class SplitError(OptlibError):
    """The base network's segments do not show a consistent subtask to package."""


# -- segments -------------------------------------------------------------------------------


@dataclass
class Segments:
    """Recorded base-network segments: one row per segment."""

    start_obs: np.ndarray
    """(n, obs_dim) observation where the high-level policy handed control to the base network."""
    end_obs: np.ndarray
    """(n, obs_dim) observation where control went back (or the episode ended)."""
    lengths: np.ndarray
    """(n,) primitive steps in the segment."""
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    """Other per-segment arrays the run recorded (episode index, success, ...)."""

    def __post_init__(self) -> None:
        self.start_obs = np.asarray(self.start_obs, dtype=np.float32)
        self.end_obs = np.asarray(self.end_obs, dtype=np.float32)
        self.lengths = np.asarray(self.lengths, dtype=np.int64).reshape(-1)
        if self.start_obs.ndim != 2 or self.start_obs.shape != self.end_obs.shape:
            raise InvalidInputError(
                f"segments: start_obs {self.start_obs.shape} and end_obs {self.end_obs.shape} "
                "must be matching (n, obs_dim) arrays"
            )
        if len(self.lengths) != len(self.start_obs):
            raise InvalidInputError(
                f"segments: {len(self.lengths)} lengths for {len(self.start_obs)} segments"
            )

    def __len__(self) -> int:
        return len(self.lengths)

    @property
    def obs_dim(self) -> int:
        return int(self.start_obs.shape[1])

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> Segments:
        """From a run's ``base_segments`` artifact (``start_obs``, ``end_obs``, ``lengths``...)."""
        missing = [k for k in ("start_obs", "end_obs", "lengths") if k not in arrays]
        if missing:
            raise InvalidInputError(f"base_segments artifact lacks {', '.join(missing)}")
        n = len(np.asarray(arrays["lengths"]).reshape(-1))
        extra = {
            k: np.asarray(v)
            for k, v in arrays.items()
            if k not in ("start_obs", "end_obs", "lengths")
            and len(np.asarray(v).shape) >= 1
            and np.asarray(v).shape[0] == n
        }
        return cls(arrays["start_obs"], arrays["end_obs"], arrays["lengths"], extra)

    def subset(self, idx: np.ndarray) -> Segments:
        return Segments(
            self.start_obs[idx],
            self.end_obs[idx],
            self.lengths[idx],
            {k: v[idx] for k, v in self.extra.items()},
        )

    def map_obs(self, fn: Callable[[np.ndarray], np.ndarray]) -> Segments:
        """The same segments with ``fn`` (an observation abstraction) applied to both ends."""
        return Segments(fn(self.start_obs), fn(self.end_obs), self.lengths, dict(self.extra))


# -- effect features ------------------------------------------------------------------------


def feature_names(env: str, obs_dim: int) -> list[str]:
    """Readable names of the observation's features (the env's documented layout if known)."""
    from optlib.envs.catalog import family

    try:
        api = family(env)
    except OptlibError:
        api = None
    fn = getattr(api, "obs_feature_names", None) if api is not None else None
    if callable(fn):  # a plugin's hook is checked against its observation when it loads
        names = list(fn())
        if len(names) == obs_dim:  # else an abstracted observation: named by index
            return names
    return [f"obs[{i}]" for i in range(obs_dim)]


def effect_mask(env: str, obs_dim: int, names: Sequence[str] | None = None) -> np.ndarray:
    """Which features may be part of an effect: the persistent ones of the env's observation.

    The family's ``persistent_features`` hook where it has one of this size (CraftWorld: the
    inventory; Kitchen: the attributes an action changes and the containment block). An
    abstracted observation whose features are named: every feature but those named for the
    view (visibility, reach, angles, pose). Unknown layouts: every feature.
    """
    own = _family_persistent(env, obs_dim)  # a family's own rule comes first
    if own is not None:
        return own
    names = list(names) if names is not None else feature_names(env, obs_dim)
    mask = np.ones(obs_dim, dtype=bool)
    for i, n in enumerate(names):
        mask[i] = n.startswith("obs[") or not _TRANSIENT.search(n)
    return mask


_TRANSIENT = re.compile(r"(visible|interactable|pitch|angle|view|window|pose)", re.I)
"""Names of features that describe the view, not the world (what no effect is read from)."""


def _family_persistent(env: str, obs_dim: int) -> np.ndarray | None:
    """The family's ``persistent_features()`` mask when it has one of this size."""
    from optlib.envs.catalog import family

    try:
        fn = getattr(family(env), "persistent_features", None)
    except OptlibError:
        return None
    mask = np.asarray(fn(), dtype=bool) if callable(fn) else None
    return mask if mask is not None and mask.shape == (obs_dim,) else None


# -- subtasks -------------------------------------------------------------------------------


@dataclass
class Subtask:
    """One group of segments sharing an effect, with the conditions learned from it."""

    effect: list[tuple[int, int, int]]
    """(dim, before, after) feature changes shared by the group."""
    initiation: Condition
    termination: Condition
    segments: np.ndarray
    """Indices (into the segments given) of the group's segments."""
    max_steps: int
    """Duration cap in primitive steps (1.5x the 95th-percentile segment length, >= 10)."""
    names: list[str] = field(default_factory=list, repr=False)

    @property
    def support(self) -> int:
        return len(self.segments)

    def effect_text(self) -> str:
        def nm(d: int) -> str:
            return self.names[d] if self.names else f"obs[{d}]"

        return ", ".join(f"{nm(d)} {b}->{a}" for d, b, a in self.effect)

    def slug(self) -> str:
        """A default option name from the effect: the first added feature, e.g. ``make_plank``."""
        adds = [d for d, b, a in self.effect if a == 1 and b == 0]
        dels = [d for d, b, a in self.effect if a == 0 and b == 1]
        d = (adds or dels)[0]
        raw = self.names[d] if self.names else f"f{d}"
        word = re.split(r"[.\[\]]", raw.strip("]"))[-1] or raw
        word = re.sub(r"[^a-z0-9]+", "_", word.lower()).strip("_") or f"f{d}"
        if word.isdigit():  # an unnamed feature (obs[6]): make_obs_6, not make_6
            word = re.sub(r"[^a-z0-9]+", "_", raw.lower()).strip("_")
        return (SLUG_PREFIXES[0] if adds else SLUG_PREFIXES[1]) + word

    def summary(self) -> dict[str, Any]:
        return {
            "effect": self.effect_text(),
            "support": self.support,
            "initiation": self.initiation.text(),
            "termination": self.termination.text(),
            "max_steps": self.max_steps,
            "initiation_metrics": self.initiation.metrics,
            "termination_metrics": self.termination.metrics,
        }


@dataclass
class SubtaskSplit:
    """What :func:`learn_subtasks` found: one subtask per effect, and the rest."""

    subtasks: list[Subtask]
    unexplained: np.ndarray
    """Indices of segments with no shared effect (the base network gave control back early)."""
    n_segments: int

    def summary(self) -> dict[str, Any]:
        return {
            "n_segments": self.n_segments,
            "n_unexplained": len(self.unexplained),
            "subtasks": [s.summary() for s in self.subtasks],
        }


def _binary(x: np.ndarray) -> np.ndarray:
    return (np.asarray(x) > 0.5).astype(np.int8)


def _classifier_metrics(cond: Condition, pos: np.ndarray, neg: np.ndarray) -> dict[str, Any]:
    tp = int(cond.holds_batch(pos).sum()) if len(pos) else 0
    fp = int(cond.holds_batch(neg).sum()) if len(neg) else 0
    tn = len(neg) - fp
    n = len(pos) + len(neg)
    return {
        "n_pos": len(pos),
        "n_neg": len(neg),
        "accuracy": (tp + tn) / n if n else math.nan,
        "precision": tp / (tp + fp) if tp + fp else math.nan,
        "recall": tp / len(pos) if len(pos) else math.nan,
    }


def learn_subtasks(
    segments: Segments,
    *,
    mask: np.ndarray | None = None,
    names: Sequence[str] | None = None,
    min_freq: float = 0.9,
    min_support: int = 5,
    min_share: float = 0.1,
    holdout: float = 0.3,
    seed: int = 0,
) -> SubtaskSplit:
    """Group ``segments`` by the effect each achieved and learn both conditions per group.

    Greedy cover: take the addition (else removal) seen in most of the remaining segments; its group is
    the segments showing it; the group's effect is every change shared by ``min_freq`` of the
    group; the segments showing the whole effect leave the pool. Repeat while a change is shared
    by ``max(min_support, min_share * n_changed)`` segments (``n_changed``: the segments that
    changed any persistent feature). Conditions are fitted on a ``1 - holdout``
    share of each group and evaluated on the rest (starts vs ends, and other groups' starts).

    Raises :class:`SplitError` when no group is large enough.
    """
    n, d = len(segments), segments.obs_dim
    if n == 0:
        raise SplitError("the run recorded no base-network segments (was the base ever picked?)")
    mask = np.ones(d, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    if mask.shape != (d,):
        raise InvalidInputError(f"effect mask of shape {mask.shape} for obs_dim {d}")
    names = list(names) if names is not None else []
    start, end = _binary(segments.start_obs), _binary(segments.end_obs)
    diff = (end - start) * mask[None, :].astype(np.int8)  # -1 removed, +1 added, 0 same
    # Shares count among the segments that changed anything: the base network is often handed
    # control for a step or two that achieve nothing, and those must not dilute the groups.
    n_changed = int((np.abs(diff).sum(1) > 0).sum())
    need = max(int(min_support), int(math.ceil(min_share * n_changed)))
    rng = np.random.default_rng(seed)

    pool = np.ones(n, dtype=bool)
    groups: list[tuple[np.ndarray, list[tuple[int, int, int]]]] = []
    whole = 0  # the most segments that made a frequent change as one whole effect
    while pool.any():
        sub = diff[pool]
        # What a subtask achieves is an addition (plank made, object placed); removals are
        # what it consumes, shared by many crafts, so they seed a group only when no addition
        # is frequent enough (a pure removal, e.g. putting the held object down).
        adds, dels = (sub > 0).sum(0), (sub < 0).sum(0)
        if adds.max() >= need:
            dim, sign = int(np.argmax(adds)), 1
        elif dels.max() >= need:
            dim, sign = int(np.argmax(dels)), -1
        else:
            break
        members = np.flatnonzero(pool & (diff[:, dim] == sign))
        md = diff[members]
        freq_add, freq_del = (md > 0).mean(0), (md < 0).mean(0)
        effect = [(int(j), 0, 1) for j in np.flatnonzero(freq_add >= min_freq)]
        effect += [(int(j), 1, 0) for j in np.flatnonzero(freq_del >= min_freq)]
        effect.sort()
        full = members[np.all([diff[members, j] == (a - b) for j, b, a in effect], axis=0)]
        if len(full) < need:  # the shared change is not one consistent effect
            whole = max(whole, len(full))
            pool[members] = False
            continue
        groups.append((full, effect))
        pool[full] = False

    if not groups:
        top = int(np.abs(diff).sum(0).max()) if n else 0
        why = (
            f"no persistent feature change is shared by {need} of them (the most common by {top})"
            if top < need
            else f"a change is shared by {top} of them, but as one whole effect by {whole} only "
            f"(< {need})"
        )
        raise SplitError(
            f"no consistent subtask in {n} base-network segments ({n_changed} changed anything): "
            f"{why}; train longer or check that the base network was used"
        )

    subtasks = []
    for gi, (idx, effect) in enumerate(groups):
        perm = rng.permutation(idx)
        n_fit = max(1, int(round(len(perm) * (1 - holdout)))) if len(perm) > 1 else 1
        fit, test = perm[:n_fit], perm[n_fit:]
        adds = [(j, b, a) for j, b, a in effect if a == 1]
        dels = [(j, b, a) for j, b, a in effect if a == 0]

        def nm(j: int) -> str:
            return names[j] if names else ""

        # Precondition: consumed features present, added ones absent (kept only where the
        # fitting segments agree, so that a feature sometimes already set does not block).
        pre = []
        for j, b, _a in effect:
            if np.mean(start[fit, j] == b) >= min_freq:
                pre.append(Literal(j, b, nm(j)))
        # Enablers: a persistent feature the subtask keeps but needs (a key held to open the
        # door) - present at min_freq of its starts, and at no more than half of the starts of
        # the base network's other segments (where it was handed control and did not do it).
        contrast = np.setdiff1d(np.arange(n), idx)
        if len(contrast) >= min_support:
            in_effect = {j for j, _b, _a in effect}
            for j in np.flatnonzero(mask):
                if int(j) in in_effect:
                    continue
                if (
                    np.mean(start[fit, j] == 1) >= min_freq
                    and np.mean(start[contrast, j] == 1) <= 0.5
                ):
                    pre.append(Literal(int(j), 1, nm(int(j))))
            pre.sort(key=lambda lit: lit.dim)
        # Termination: the additions reached (a pure removal: the removals).
        term = [Literal(j, a, nm(j)) for j, _b, a in (adds or dels)]
        init_c, term_c = Condition(pre), Condition(term)
        others = np.concatenate(
            [g for k, (g, _e) in enumerate(groups) if k != gi] or [np.zeros(0, dtype=int)]
        ).astype(int)
        eval_idx = test if len(test) else fit
        init_c.metrics = _classifier_metrics(
            init_c, start[eval_idx], np.concatenate([end[eval_idx], start[others]])
        )
        term_c.metrics = _classifier_metrics(term_c, end[eval_idx], start[eval_idx])
        init_c.metrics["evaluated_on"] = "held-out" if len(test) else "training"
        term_c.metrics["evaluated_on"] = init_c.metrics["evaluated_on"]
        lens = segments.lengths[idx]
        cap = int(max(10, math.ceil(1.5 * float(np.percentile(lens, 95)))))
        subtasks.append(Subtask(effect, init_c, term_c, idx, cap, names))

    explained = np.concatenate([g for g, _e in groups])
    unexplained = np.setdiff1d(np.arange(n), explained)
    return SubtaskSplit(subtasks, unexplained, n)


def landing_names(
    names: Sequence[str], given: str | None, exists: Callable[[str], bool], force: bool = False
) -> list[str]:
    """The names of the new options that land (``names``: their effect slugs, in order).

    With a ``given`` name: that name for one, ``NAME_1``, ``NAME_2``... for several (only what
    lands is numbered), refused where the library has it already unless ``force``. Without: the slugs, where one is taken - by a library option
    (``exists``) or an earlier new one - numbered from 2 (``make_bridge_2``): one name, one
    behaviour, since a later version of a name would stand in for it wherever it is offered.
    """
    if given is not None:
        out = [given] if len(names) == 1 else [f"{given}_{i + 1}" for i in range(len(names))]
        for n in out:  # the same rule: a given name that is taken would add a version of it
            if exists(n) and not force:
                from optlib.annexation.errors import DuplicateOptionError

                raise DuplicateOptionError(
                    f"name {n!r} is taken by a library option: a new version of it would stand "
                    "in for it wherever it is offered (choose another name, or force it)"
                )
        return out
    out: list[str] = []
    for n in names:
        cand, k = n, 1
        while cand in out or exists(cand):
            k += 1
            cand = f"{n}_{k}"
        out.append(cand)
    return out
