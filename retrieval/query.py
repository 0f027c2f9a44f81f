"""A loaded index in memory answering queries: :class:`RetrievalIndex` (the QGN, the key matrix,
the options' roles) and :class:`Retrieved`, one option it returns.

No library here: :func:`optlib.retrieval.index.load_index` builds a :class:`RetrievalIndex` from
the library's stored index.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from optlib.core.errors import InvalidInputError
from optlib.retrieval.model import IndexModel, ModelConfig, features
from optlib.retrieval.roles import RoleTable
from optlib.retrieval.scoring import KeyScorer
from optlib.retrieval.topp import Selection, select, selection, sigmoid

FALLBACK_TOP_P = 0.95


@dataclass
class Retrieved:
    """One retrieved option."""

    name: str
    ref: str
    version: int
    prob: float
    """Affinity: the model's probability that the option is in a successful trajectory."""
    needed: bool | None
    """Whether the task's planner needs it, or its role (shortest plan); ``None`` when unknown."""
    role: str | None = None
    """What it does (the library's role): the retrieved set holds one option per role."""
    success: float | None = None
    """Its recorded evaluation success (``None``: none recorded), which chose it in its role."""
    members: int = 1
    """How many of the index's options play its role (the others were not returned)."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _split_ref(ref: str) -> tuple[str, int]:
    name, _, v = ref.rpartition("@")
    try:
        return name, int(v)
    except ValueError as exc:
        raise InvalidInputError(f"malformed option ref {ref!r} (want name@version)") from exc


class RetrievalIndex:
    """A loaded index: the QGN and the key matrix, ready to answer queries."""

    def __init__(
        self,
        env: str,
        name: str,
        refs: Sequence[str],
        keys: np.ndarray,
        model_cfg: ModelConfig,
        query_weights: dict[str, np.ndarray],
        config: dict[str, Any],
        *,
        backend: str = "float32",
        roles: Sequence[str] | None = None,
        success: Sequence[float | None] | None = None,
    ) -> None:
        self.env = env
        self.name = name
        self.refs = list(refs)
        self.names, self.versions = (
            zip(*(_split_ref(r) for r in self.refs), strict=True) if refs else ((), ())
        )
        self.config = dict(config)
        self.model_cfg = model_cfg
        self.model = IndexModel(model_cfg, n_options=0)
        self.model.load_query_state(query_weights)
        self.model.eval()
        keys = np.asarray(keys, dtype=np.float32)
        if keys.shape != (len(self.refs), model_cfg.dim):
            raise InvalidInputError(
                f"index {name!r}: keys have shape {keys.shape}, expected ({len(self.refs)}, {model_cfg.dim})"
            )
        self.scorer = KeyScorer(keys, backend=backend)
        roles = list(self.names) if roles is None else list(roles)
        success = [None] * len(self.refs) if success is None else list(success)
        if len(roles) != len(self.refs) or len(success) != len(self.refs):
            raise InvalidInputError(f"index {name!r}: one role and one success per option")
        self.roles = RoleTable.build(roles, success)
        """The options' roles (default: their names) and recorded successes."""

    @property
    def keys(self) -> np.ndarray:
        return self.scorer.keys

    @property
    def default_top_p(self) -> float:
        return float(self.config.get("default_top_p", FALLBACK_TOP_P))

    @torch.no_grad()
    def query(
        self, obs: np.ndarray, goal: np.ndarray, state: np.ndarray | None = None
    ) -> np.ndarray:
        """The query vector for one task instance (``state``: the family's state descriptor
        of the initial state, which an index fitted with one needs)."""
        cfg = self.model_cfg
        obs = np.asarray(obs, dtype=np.float32).ravel()
        if cfg.obs_dim == 0:  # an index that reads only the state descriptor
            obs = obs[:0]
        if cfg.state_dim and state is None:
            raise InvalidInputError(
                f"index {self.name!r} reads the initial state's descriptor "
                f"({cfg.state_dim} values): pass state="
            )
        sd = None
        if cfg.state_dim:
            sd = np.asarray(state, dtype=np.float32).ravel()
        x = features(obs, np.asarray(goal).ravel(), sd)
        if x.shape[1] != cfg.obs_dim + cfg.state_dim + cfg.goal_dim:
            raise InvalidInputError(
                f"index {self.name!r} expects obs of {cfg.obs_dim}, state of {cfg.state_dim} "
                f"and goal of {cfg.goal_dim} values, got {x.shape[1]} in all"
            )
        return self.model.query_net(torch.from_numpy(x))[0].numpy()

    def affinities(
        self, obs: np.ndarray, goal: np.ndarray, state: np.ndarray | None = None
    ) -> np.ndarray:
        """sigmoid(query . key) for every option of the index (float32 [n])."""
        from optlib.retrieval.topp import sigmoid

        return sigmoid(self.keys @ self.query(obs, goal, state))

    def select(
        self,
        obs: np.ndarray,
        goal: np.ndarray,
        *,
        top_p: float | None = None,
        top_k: int | None = None,
        threshold: float | None = None,
        needed: set[str] | None = None,
        state: np.ndarray | None = None,
        dedupe: bool = True,
        exclude: Iterable[str] = (),
    ) -> list[Retrieved]:
        """The retrieved options (best first); default mode: top-p at the calibrated p.

        ``dedupe`` (default): one option per role (:mod:`optlib.retrieval.roles`): each role is
        answered by its most reliable option (recorded success, then affinity), and the mode
        selects roles by that option's affinity. ``exclude``: option names
        or refs never returned (e.g. a stream's removed options): their roles are answered by
        their other options, and they take no part in the normaliser."""
        sel = selection(top_p=top_p, top_k=top_k, threshold=threshold) or Selection(
            "top_p", self.default_top_p
        )
        q = self.query(obs, goal, state)
        allowed = self._allowed(exclude)
        rt = self.roles
        if allowed is None and not (dedupe and rt.grouped):
            idx, aff = self.scorer.retrieve(q, sel)  # every option its own role: as ever
            return [self._retrieved(i, float(a), needed) for i, a in zip(idx, aff, strict=True)]
        logits = np.array(self.scorer.logits(q), dtype=np.float32)
        if allowed is not None:
            logits[~allowed] = -np.inf
        if not dedupe:
            idx, _ = select(logits, sel)
            if allowed is not None:
                idx = idx[allowed[idx]]
            aff = sigmoid(self.keys[idx] @ q) if len(idx) else np.zeros(0, np.float32)
            order = np.lexsort((idx, -aff))
            return [self._retrieved(int(idx[k]), float(aff[k]), needed) for k in order]
        groups, _ = select(rt.role_logits(logits, allowed), sel)
        out = []
        for g in groups.tolist():
            m = rt.members(g)
            if allowed is not None:
                m = m[allowed[m]]
            if len(m) == 0:  # every option of the role excluded
                continue
            lg = self.keys[m] @ q  # exact float32 (the int8 backend's logits are approximate)
            i = rt.pick(m, lg)
            a = float(sigmoid(lg[m == i])[0])
            out.append(self._retrieved(i, a, needed, len(m)))
        return out

    def _allowed(self, exclude: Iterable[str]) -> np.ndarray | None:
        """Bool mask of the options not excluded by name or ref (None: nothing excluded)."""
        if isinstance(exclude, str):
            raise InvalidInputError("exclude must be a list of option names or refs")
        ex = set(exclude)
        if not ex:
            return None
        return np.array(
            [not (n in ex or r in ex) for n, r in zip(self.names, self.refs, strict=True)],
            dtype=bool,
        )

    def _retrieved(
        self,
        i: int,
        prob: float,
        needed: set[str] | None,
        members: int | None = None,
    ) -> Retrieved:
        i = int(i)
        rt = self.roles
        role = str(rt.roles[i])
        s = rt.success[i]
        return Retrieved(
            name=self.names[i],
            ref=self.refs[i],
            version=int(self.versions[i]),
            prob=prob,
            needed=None if needed is None else (self.names[i] in needed or role in needed),
            role=role,
            success=None if np.isnan(s) else float(s),
            members=int(rt.counts[rt.role_id[i]]) if members is None else int(members),
        )
