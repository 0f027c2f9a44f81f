"""One option per role: grouping an index's options by what they do, and choosing among them.

A library grows duplicates: older versions, a subtask annexed twice from different runs, a
learned option doing what a pre-encoded one does. Keys fitted jointly keep only one of them per
needed role (the labelled one); keys fitted one by one cannot tell them apart, so every copy of
a needed role comes back. Retrieval therefore works on **roles** (the library's
``option_roles``, :mod:`optlib.library.roles`):

* each role is answered by its most reliable option: the highest recorded evaluation success
  (an option with none ranks below every recorded one), then the higher affinity, then index
  order (:class:`RoleTable`);
* a role's affinity is that option's (the probability that the option offered for it is in a
  successful trajectory); top-p, top-k and thresholds select roles, so copies neither come
  back twice nor inflate the top-p normaliser.

Roles come from the library and need no knowledge of the options at run time: versions of a
name share one; a caller declares one; and when a key is fitted one by one
(:func:`optlib.retrieval.keys.fit_option_key`), the new option joins the role of the option
whose affinities coincide with its own over the index's training instances
(:func:`coinciding_role`): a Pearson correlation of at least :data:`COINCIDE` with that role's
best match, and no other role within :data:`MARGIN` of it. Where two roles coincide with it
alike (options that are always needed together, e.g. the Kitchen's toaster steps), it is left
a role of its own: a redundant option is kept rather than a needed role lost. Behaviour recorded at annexation
(the option's closest library options by behaviour, ``metadata.duplicate_check.closest``) vetoes
a match it contradicts.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from optlib.retrieval.topp import sigmoid

COINCIDE = 0.8
"""Least correlation of affinities over the index's instances for a new option to join a role
(the planner's needs of distinct CraftWorld options correlate <= 0.40 on varied instances, the
Kitchen's <= 0.88 but for three toaster steps always needed together; copies fitted on where
their role worked correlate 0.79-1.0 with it, see docs/retrieval.md)."""
MARGIN = 0.05
"""A second role within this of the best one's correlation (and above :data:`COINCIDE`) makes
the match ambiguous: the new option could be either."""
MIN_AFFINITY = 0.05
"""A new option whose affinity stays below this on every instance is never retrieved: not
grouped (its correlations would be noise)."""
BEHAVIOUR_VETO = 0.5
"""A recorded behaviour agreement below this with the matched option (over >= 1 changed start
state) means the new option does something else: no ``keys`` role."""
_CHUNK = 1 << 14
_FLAT = 1e-9  # affinities whose centred norm is below this do not vary


def correlations(keys: np.ndarray, queries: np.ndarray, new: np.ndarray) -> np.ndarray:
    """Pearson correlation of every key's affinities with ``new`` (affinities [n_q]) over the
    queries [n_q, dim] (0 for a key whose affinities do not vary), in chunks of keys."""
    a = np.asarray(new, dtype=np.float64)
    a = a - a.mean()
    na = float(np.sqrt((a * a).sum()))
    out = np.zeros(keys.shape[0], dtype=np.float64)
    if na < _FLAT or keys.shape[0] == 0:
        return out
    for s in range(0, keys.shape[0], _CHUNK):
        b = sigmoid(queries @ keys[s : s + _CHUNK].T).astype(np.float64)  # [n_q, chunk]
        b -= b.mean(axis=0)
        nb = np.sqrt((b * b).sum(axis=0))
        num = a @ b
        with np.errstate(invalid="ignore", divide="ignore"):
            out[s : s + _CHUNK] = np.where(nb > _FLAT, num / (na * np.maximum(nb, _FLAT)), 0.0)
    return out


def _vetoed(closest: Sequence[Mapping[str, Any]], refs: set[str], names: set[str]) -> bool:
    for c in closest or ():
        if not isinstance(c, Mapping):
            continue
        hit = c.get("ref") in refs or c.get("name") in names
        n, agreement = c.get("n"), c.get("agreement")
        if hit and isinstance(n, (int, float)) and n >= 1 and isinstance(agreement, (int, float)):
            if agreement < BEHAVIOUR_VETO:
                return True
    return False


def coinciding_role(
    keys: np.ndarray,
    refs: Sequence[str],
    roles: Sequence[str],
    queries: np.ndarray,
    new_key: np.ndarray,
    *,
    threshold: float = COINCIDE,
    closest: Sequence[Mapping[str, Any]] = (),
) -> dict[str, Any]:
    """Which existing role a newly keyed option plays, from its affinities on ``queries``
    (the index's training instances): ``{"role": str | None, "with": ref, "agreement": r,
    "runner_up": {"role", "with", "agreement"} | None, "reason": str, "instances": n}``.

    ``keys`` / ``refs`` / ``roles``: the index's other options. ``role`` is None when the new
    option is never retrieved, coincides with no role, coincides with two roles (ambiguous) or
    its recorded behaviour (``closest``) says it does something else than the match."""
    new = sigmoid(queries @ np.asarray(new_key, dtype=np.float32))
    base = {"instances": int(queries.shape[0]), "threshold": float(threshold)}
    if queries.shape[0] < 2 or len(refs) == 0:
        return {**base, "role": None, "reason": "nothing to compare with"}
    if float(new.max()) < MIN_AFFINITY:
        return {**base, "role": None, "reason": "never retrieved on the index's instances"}
    r = correlations(np.asarray(keys, dtype=np.float32), queries, new)
    best: dict[str, int] = {}  # role -> index of its best-correlated option
    for i, role in enumerate(roles):
        j = best.get(role)
        if j is None or r[i] > r[j]:
            best[role] = i
    ranked = sorted(best.items(), key=lambda kv: (-r[kv[1]], kv[1]))
    (role1, i1), second = ranked[0], (ranked[1] if len(ranked) > 1 else None)
    out = {
        **base,
        "with": refs[i1],
        "agreement": float(r[i1]),
        "runner_up": (
            None
            if second is None
            else {"role": second[0], "with": refs[second[1]], "agreement": float(r[second[1]])}
        ),
    }
    if r[i1] < threshold:
        return {**out, "role": None, "reason": "coincides with no role"}
    if second is not None and r[second[1]] >= threshold and r[i1] - r[second[1]] < MARGIN:
        return {**out, "role": None, "reason": "ambiguous: coincides with two roles"}
    members = {refs[i] for i, ro in enumerate(roles) if ro == role1}
    if _vetoed(closest, members, {m.rpartition("@")[0] for m in members}):
        return {**out, "role": None, "reason": "its recorded behaviour differs from the match"}
    return {**out, "role": role1, "reason": "coincides"}


@dataclass
class RoleTable:
    """The roles of an index's options and their recorded successes, for selection by role."""

    roles: list[str]
    success: np.ndarray
    """float64 per option, NaN where unknown."""

    def __post_init__(self) -> None:
        self.names, self.role_id = np.unique(
            np.asarray(self.roles, dtype=object), return_inverse=True
        )
        self.role_id = self.role_id.astype(np.int64)
        self.order = np.argsort(self.role_id, kind="stable")
        counts = np.bincount(self.role_id, minlength=len(self.names))
        self.starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        self.counts = counts
        self.grouped = bool(len(self.names) < len(self.roles))
        # reliability rank: the recorded success, -1 (below any) where unknown
        self.rank = np.where(np.isnan(self.success), -1.0, self.success)
        self._top = self.top_tier(None)

    def top_tier(self, allowed: np.ndarray | None) -> np.ndarray:
        """Bool mask of the options that answer their role (among ``allowed``): those of the
        role's best recorded success (unknown counts below any); the logit decides among them."""
        rank = self.rank if allowed is None else np.where(allowed, self.rank, -np.inf)
        best = np.maximum.reduceat(rank[self.order], self.starts)
        top = rank == best[self.role_id]
        return top if allowed is None else top & allowed

    @classmethod
    def build(cls, roles: Sequence[str], success: Sequence[float | None]) -> RoleTable:
        s = np.array([np.nan if v is None else float(v) for v in success], dtype=np.float64)
        return cls([str(r) for r in roles], s)

    def members(self, g: int) -> np.ndarray:
        """Option indices of role ``g`` (index order)."""
        return self.order[self.starts[g] : self.starts[g] + self.counts[g]]

    def role_logits(self, logits: np.ndarray, allowed: np.ndarray | None = None) -> np.ndarray:
        """Per role, the logit of the option that answers it (:meth:`pick`: the highest logit
        among its options of the best recorded success; ``allowed``: among those), float32
        [n_roles]; -inf for a role with no allowed option."""
        top = self._top if allowed is None else self.top_tier(allowed)
        lg = np.where(top, np.asarray(logits, dtype=np.float32), np.float32(-np.inf))
        return np.maximum.reduceat(lg[self.order], self.starts)

    def pick(self, members: np.ndarray, logits: np.ndarray) -> int:
        """The option answering a role among ``members`` (option indices) with their
        ``logits``: best recorded success (unknown last), then the higher logit, then index
        order."""
        m = np.asarray(members, dtype=np.int64)
        s = self.success[m]
        known = ~np.isnan(s)
        order = np.lexsort((m, -np.asarray(logits), -np.where(known, s, -1.0), ~known))
        return int(m[order[0]])
