"""The option index of an env family, stored in the library: fit, load, retrieve, grow.

An index is named after its env family (``"craftworld"``, ``"kitchen"``). Its keys live in the
library's keys table (one row per option ref); the query network's weights, the model shapes and
the calibrated default p live in the library's index record; every fit also records a run row
with its metrics.

>>> from optlib.library import OptionLibrary
>>> lib = OptionLibrary.open("optlib.db")
>>> metrics = fit_index(lib, "craftworld", tasks=2000, epochs=30, seed=0)
>>> for r in retrieve(lib, "craftworld", "bridge", seed=7):
...     print(r.ref, round(r.prob, 3), r.needed)
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.core.progress import progress
from optlib.core.seeding import seed_everything
from optlib.core.version import versions
from optlib.envs.catalog import family
from optlib.retrieval import data as D
from optlib.retrieval.metrics import (
    baselines,
    calibrate_top_p,
    calibration,
    evaluate,
    modal_sets,
    set_metrics,
    top_k_sets,
    varying_share,
)
from optlib.retrieval.model import (
    IndexModel,
    ModelConfig,
    features,
    fit_key,
    predict_logits,
    train_bce,
)
from optlib.retrieval.roles import RoleTable, coinciding_role
from optlib.retrieval.scoring import KeyScorer
from optlib.retrieval.topp import Selection, select, selection, sigmoid

DEFAULTS: dict[str, dict[str, Any]] = {
    # budgets that reach the targets on the held-out splits (see docs/retrieval.md)
    "craftworld": {"tasks": 4000, "epochs": 20, "eval_tasks": 500},
    "kitchen": {"tasks": 8000, "epochs": 20, "eval_tasks": 500},  # 4000: set ratio 1.17-1.24
}
FALLBACK_TOP_P = 0.95
HIDDEN = (512, 512)
"""QGN hidden widths (512 over 256: unseen Kitchen composites 0.944 -> 0.969 recall)."""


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


@dataclass
class UsageLabel:
    """An option set seen in a successful run of a task instance (extra training labels)."""

    task: str
    seed: int
    refs: list[str]


USAGE_RUN_KIND = "retrieval-usage"


def add_usage_labels(
    lib, env: str, labels: Iterable[UsageLabel], *, run_id: int | None = None
) -> int:
    """Record option sets used in successful runs as extra training labels for ``env``'s index.

    The next :func:`fit_index` of ``env`` adds them to the planner's labels (an option in a
    usage label counts as needed on that task instance). Stored as one run row of kind
    ``retrieval-usage`` (``run_id``: the training run they came from); returns its id.
    """
    env = _env_key(env)
    labels = list(labels)
    if not labels:
        raise InvalidInputError("no usage labels given")
    api = family(env)
    rows = []
    for u in labels:
        if not isinstance(u, UsageLabel):
            raise InvalidInputError(f"a usage label must be a UsageLabel, got {u!r}")
        D.check_task(api, u.task)
        refs = [lib.get(r).ref for r in u.refs]  # NotFoundError for an unknown option
        rows.append({"task": u.task, "seed": int(u.seed), "refs": refs})
    return lib.add_run(
        kind=USAGE_RUN_KIND,
        env=env,
        task=None,
        config={"labels": rows, "source_run": run_id},
        metrics={"labels": len(rows)},
    )


def usage_labels(lib, env: str) -> list[UsageLabel]:
    """Every usage label recorded for ``env`` (oldest first)."""
    out = []
    for run in lib.runs(kind=USAGE_RUN_KIND, env=_env_key(env)):
        for row in run.config.get("labels", []):
            out.append(UsageLabel(row["task"], int(row["seed"]), list(row["refs"])))
    return out


def _split_ref(ref: str) -> tuple[str, int]:
    name, _, v = ref.rpartition("@")
    try:
        return name, int(v)
    except ValueError as exc:
        raise InvalidInputError(f"malformed option ref {ref!r} (want name@version)") from exc


def _env_key(env: str) -> str:
    api = family(env)  # raises NotFoundError for an unknown env
    return api.FAMILY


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


# -- library plumbing -------------------------------------------------------------------------
def _env_options(lib, env: str, *, register: bool = True) -> list:
    recs = lib.find(env=env)
    if not recs and register:
        from optlib.envs.builtins import builtin_specs
        from optlib.library.builtins import register_options

        register_options(lib, builtin_specs())
        recs = lib.find(env=env)
    if not recs:
        raise NotFoundError(f"the library has no options for env {env!r}")
    return sorted(recs, key=lambda r: (r.name, r.version))


def load_index(
    lib, env: str, *, index: str | None = None, backend: str = "float32"
) -> RetrievalIndex:
    """The stored index of ``env`` (named ``env`` unless ``index`` is given).

    Raises :class:`NotFoundError` when the env has no index yet.
    """
    env = _env_key(env)
    name = index or env
    try:
        meta, weights = lib.load_index(name)
    except NotFoundError as exc:
        raise NotFoundError(
            f"env {env!r} has no index {name!r} yet (run: optlib index fit --env {env})"
        ) from exc
    refs, keys = lib.keys(name)
    config = dict(meta.get("config") or {})
    if not weights or "model" not in config:
        raise NotFoundError(
            f"index {name!r} has no query network (run: optlib index fit --env {env})"
        )
    model_cfg = ModelConfig.from_dict(config["model"])
    order = config.get("refs")
    if order:  # keep the stored order (keys() may return refs sorted differently)
        pos = {r: i for i, r in enumerate(refs)}
        known = [r for r in order if r in pos] + [r for r in refs if r not in set(order)]
        keys = np.asarray(keys)[[pos[r] for r in known]]
        refs = known
    roles = lib.roles(refs) if refs else {}
    success = lib.success(refs) if refs else {}
    return RetrievalIndex(
        env,
        name,
        refs,
        keys,
        model_cfg,
        weights,
        config,
        backend=backend,
        roles=[roles[r] for r in refs],
        success=[success[r] for r in refs],
    )


def _labels(examples: Sequence[D.Example], names: Sequence[str]) -> np.ndarray:
    col = {}
    for j, n in enumerate(names):
        col.setdefault(n, []).append(j)
    y = np.zeros((len(examples), len(names)), dtype=np.float32)
    for i, ex in enumerate(examples):
        for n in ex.needed:
            for j in col.get(n, ()):
                y[i, j] = 1.0
    return y


def _plan_sets(examples: Sequence[D.Example], names: Sequence[str]) -> list[list[set[int]]]:
    col = {n: j for j, n in enumerate(names)}
    return [[{col[o] for o in p if o in col} for p in ex.plans] for ex in examples]


def _xy(
    examples: Sequence[D.Example], names: Sequence[str], state: bool = False, obs: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Inputs (with the state descriptors when ``state``, without the observations unless
    ``obs``) and labels of ``examples``."""
    sd = np.stack([e.state for e in examples]) if state else None
    o = np.stack([e.obs if obs else e.obs[:0] for e in examples])
    x = features(o, np.stack([e.goal for e in examples]), sd)
    return x, _labels(examples, names)


def _io(model: IndexModel) -> tuple[bool, bool]:
    """(reads the state descriptor, reads the observation): :func:`_xy`'s flags for ``model``."""
    return model.cfg.state_dim > 0, model.cfg.obs_dim > 0


def fit_model(
    train: Sequence[D.Example],
    names: Sequence[str],
    *,
    epochs: int,
    seed: int,
    dim: int = 64,
    hidden: Sequence[int] = HIDDEN,
    lr: float = 3e-3,
    batch_size: int = 32,
    dropout: float = 0.0,
    weight_decay: float = 0.0,
    desc: str = "index",
    state: bool = False,
    obs: bool = True,
) -> tuple[IndexModel, list[float]]:
    """Train a fresh index model on examples labelled over option ``names`` (no library);
    ``desc`` labels its progress bar of epochs; ``state``: the query also reads the examples'
    state descriptors (where they have them); ``obs=False``: not their observations."""
    seed_everything(seed)
    state = bool(state and train[0].state is not None)
    obs = bool(obs or not state)  # a query reads at least one of them
    x, y = _xy(train, names, state, obs)
    cfg = ModelConfig(
        obs_dim=int(train[0].obs.shape[0]) if obs else 0,
        goal_dim=int(train[0].goal.shape[0]),
        dim=int(dim),
        hidden=[int(h) for h in hidden],
        dropout=float(dropout),
        state_dim=int(train[0].state.shape[0]) if state else 0,
    )
    model = IndexModel(cfg, len(names))
    hist = train_bce(
        model,
        x,
        y,
        epochs=epochs,
        seed=seed,
        lr=lr,
        batch_size=batch_size,
        weight_decay=weight_decay,
        desc=desc,
    )
    return model, hist


def evaluate_model(
    model: IndexModel,
    examples: Sequence[D.Example],
    names: Sequence[str],
    sel: Selection,
) -> dict[str, float]:
    """Held-out metrics of ``model`` on ``examples`` with selection ``sel``."""
    x, y = _xy(examples, names, *_io(model))
    return evaluate(predict_logits(model, x), y, sel, _plan_sets(examples, names))


def _needed_cols(examples: Sequence[D.Example], names: Sequence[str]) -> list[set[int]]:
    return [set(np.flatnonzero(row > 0.5).tolist()) for row in _labels(examples, names)]


def compare(
    model: IndexModel,
    examples: Sequence[D.Example],
    names: Sequence[str],
    sel: Selection,
    table: dict[str, frozenset[int]],
    family_cols: Sequence[int],
) -> dict[str, Any]:
    """Our held-out metrics beside the baselines on the same instances: the goal-only lookup
    (``table``), all the family's options, OI-HRL's full pool; ``ours_at_lookup_size``: our
    ``k`` best options with ``k`` the lookup's set size for that goal (equal set sizes);
    ``varying_share``: instances whose needed set is not their goal's most common one;
    ``calibration``: the affinities' expected calibration error."""
    from optlib.retrieval.metrics import lookup

    x, y = _xy(examples, names, *_io(model))
    logits = predict_logits(model, x)
    plans = _plan_sets(examples, names)
    out: dict[str, Any] = evaluate(logits, y, sel, plans)
    needed = _needed_cols(examples, names)
    tasks = [e.task for e in examples]
    out["varying_share"] = varying_share(tasks, needed, table)
    out["baselines"] = baselines(tasks, needed, table, len(names), family_cols, plans)
    ks = [len(lookup(table, t) or ()) for t in tasks]
    out["ours_at_lookup_size"] = set_metrics(top_k_sets(logits, ks), needed, plans)
    cal = calibration(logits, y)
    out["calibration"] = {k: v for k, v in cal.items() if k != "bins"}
    out["calibration_bins"] = cal["bins"]
    return out


def fit_index(
    lib,
    env: str,
    *,
    tasks: int | None = None,
    epochs: int | None = None,
    seed: int = 0,
    dim: int = 64,
    index: str | None = None,
    eval_tasks: int | None = None,
    hidden: Sequence[int] = HIDDEN,
    lr: float = 3e-3,
    batch_size: int = 32,
    dropout: float = 0.2,
    weight_decay: float = 0.01,
    usage: Iterable[UsageLabel] | None = None,
    target_recall: float = 0.995,
    generated_tasks: int | None = None,
    task_names: Sequence[str] | None = None,
    vary: bool = True,
    state: bool = True,
    obs: bool = False,
) -> dict[str, Any]:
    """Train the index of ``env`` over the library's options for it and store it.

    ``vary``: the instances are the family's varied ones (its ``reset_instance`` hook), whose
    needed options depend on the initial state, not only on the goal; ``state``: the query
    reads the family's state descriptor of the initial state; ``obs``: and the observation too
    (off by default: beside the descriptor, the 2091 / 680 observation values only add noise,
    see docs/retrieval.md).

    ``tasks`` training (task, seed) instances labelled by the planner and by ``usage`` labels
    (default: those recorded with :func:`add_usage_labels`); ``epochs`` passes of BCE. The default p is the smallest that reaches
    ``target_recall`` on validation instances. Returns the metrics (also stored in a run row):
    per held-out split ``recall``, ``precision``, ``mean_set``, ``mean_needed``, ``set_ratio``...
    """
    env = _env_key(env)
    api = family(env)
    d = DEFAULTS.get(env, DEFAULTS["craftworld"])
    tasks = int(tasks if tasks is not None else d["tasks"])
    epochs = int(epochs if epochs is not None else d["epochs"])
    eval_tasks = int(eval_tasks if eval_tasks is not None else d["eval_tasks"])
    if tasks < 1 or epochs < 1 or eval_tasks < 1 or dim < 1:
        raise InvalidInputError("tasks, epochs, eval tasks and dim must all be >= 1")
    name = index or env
    if generated_tasks is None and task_names is None:
        generated_tasks = D.default_generated(api)  # stored resolved: later rehearsal matches
    recs = _env_options(lib, env)
    refs = [r.ref for r in recs]
    names = [r.name for r in recs]

    splits = D.split_pairs(
        api,
        n_train=tasks,
        n_eval=eval_tasks,
        seed=seed,
        generated_tasks=generated_tasks,
        task_names=task_names,
    )
    # A fit takes minutes: one bar over its phases (each split's examples, training, evaluation,
    # storing) above the bars of the phase at hand. Quiet off a terminal and in CI; on an error
    # the bar goes with the frame (tqdm closes itself when collected).
    phases = progress(total=len(splits) + 3, desc=f"fit index {env}")
    ex = {}
    for k, v in splits.items():
        phases.set_postfix_str(f"examples: {k}")
        ex[k] = D.collect(api, v, desc=f"{env} {k}", vary=vary)
        phases.update(1)
    usage = usage_labels(lib, env) if usage is None else list(usage)
    usage_by: dict[tuple[str, int], set[str]] = {}
    ref_name = dict(zip(refs, names, strict=True))
    for u in usage:
        unknown = [r for r in u.refs if r not in ref_name]
        if unknown:
            raise NotFoundError(
                f"usage label names options not in the {env} library: {', '.join(unknown)}"
            )
        usage_by.setdefault((u.task, int(u.seed)), set()).update(ref_name[r] for r in u.refs)
    for e in ex["train"]:
        e.extra |= usage_by.pop((e.task, e.seed), set())
    # usage labels on instances outside the sampled grid become training examples of their own
    extra_ex = D.collect(api, list(usage_by), desc="usage", vary=vary) if usage_by else []
    for e in extra_ex:
        e.extra |= usage_by[(e.task, e.seed)]
    train = ex["train"] + extra_ex
    if not train:
        raise InvalidInputError(f"no solvable training instances for env {env}")

    phases.set_postfix_str("training")
    model, hist = fit_model(
        train,
        names,
        epochs=epochs,
        seed=seed,
        dim=dim,
        hidden=hidden,
        lr=lr,
        batch_size=batch_size,
        dropout=dropout,
        weight_decay=weight_decay,
        desc=f"{env} epochs",
        state=state,
        obs=obs,
    )
    phases.update(1)
    phases.set_postfix_str("evaluation")
    xv, yv = _xy(ex["val"], names, *_io(model))
    p, _ = calibrate_top_p(predict_logits(model, xv), yv, target_recall=target_recall)
    sel = Selection("top_p", p)
    metrics: dict[str, Any] = {"top_p": p, "train_loss": hist[-1], "options": len(refs)}
    table = modal_sets([e.task for e in train], _needed_cols(train, names))
    own = set(api.option_names())
    family_cols = [j for j, n in enumerate(names) if n in own]
    for split in ("val", "unseen_seeds", "unseen_combos", "unseen_tasks"):
        if ex.get(split):
            metrics[split] = compare(model, ex[split], names, sel, table, family_cols)
    metrics["train_examples"] = len(train)
    metrics["vary"] = bool(vary)
    metrics["state_dim"] = model.cfg.state_dim
    phases.update(1)
    phases.set_postfix_str("storing")

    config = {
        "model": model.cfg.to_dict(),
        "refs": refs,
        "default_top_p": p,
        "tasks": tasks,
        "epochs": epochs,
        "eval_tasks": eval_tasks,
        "seed": seed,
        "lr": lr,
        "batch_size": batch_size,
        "dropout": dropout,
        "weight_decay": weight_decay,
        "target_recall": target_recall,
        "generated_tasks": generated_tasks,
        "task_names": None if task_names is None else list(task_names),
        "usage_labels": len(usage),
        "vary": bool(vary),
        "state": model.cfg.state_dim > 0,
        "obs": model.cfg.obs_dim > 0,
        "versions": versions(),
    }
    keys = model.keys.detach().numpy().astype(np.float32)
    with lib.transaction():
        if name in {m["name"] for m in lib.indexes()}:  # drop keys of options no longer indexed
            stale = [r for r in lib.keys(name)[0] if r not in set(refs)]
            if stale:
                lib.delete_keys(name, stale)
        run_id = lib.add_run(
            kind="index-fit", env=env, task=None, config=config, metrics=metrics, seed=seed
        )
        lib.save_index(
            name,
            env=env,
            dim=dim,
            weights=model.query_state(),
            config=config,
            metrics=metrics,
            run_id=run_id,
        )
        lib.set_keys(name, {r: keys[i] for i, r in enumerate(refs)})
    phases.update(1)
    phases.close()
    metrics["run_id"] = run_id
    metrics["index"] = name
    return metrics


def retrieve(
    lib,
    env: str,
    task: str,
    *,
    seed: int = 0,
    top_p: float | None = None,
    top_k: int | None = None,
    threshold: float | None = None,
    obs: np.ndarray | None = None,
    index: str | None = None,
    vary: bool = False,
    state: np.ndarray | None = None,
    dedupe: bool = True,
    exclude: Iterable[str] = (),
) -> list[Retrieved]:
    """The options retrieved for ``task`` on the world of ``seed`` (or for a given ``obs``,
    with ``state``, its state descriptor, for an index that reads one).

    One option per role (``dedupe``, the default; :meth:`RetrievalIndex.select`): options that
    do the same thing come back once, as the one with the best recorded success. ``exclude``:
    names or refs never offered (their roles are answered by their other options).

    ``vary``: the family's varied instance of ``seed`` (as the index's instances are, see
    :func:`fit_index`) rather than the env's default world of that seed (what a training env
    resets to). ``needed`` marks the options of the planner's shortest plan from the reset state
    (``None`` when ``obs`` is given, since the state behind it is unknown).
    """
    sel = selection(top_p=top_p, top_k=top_k, threshold=threshold)  # validate first
    env = _env_key(env)
    api = family(env)
    D.check_task(api, task)
    idx = load_index(lib, env, index=index)
    kw: dict[str, Any] = {} if sel is None else {sel.mode: sel.value}
    kw.update(dedupe=dedupe, exclude=list(exclude) if not isinstance(exclude, str) else exclude)
    goal = np.asarray(api.goal_descriptor(task), dtype=np.float32)
    if obs is not None:
        return idx.select(obs, goal, state=state, **kw)
    ex = D.make_example(api, task, seed, vary=vary)
    return idx.select(ex.obs, goal, needed=ex.needed if ex.plans else None, state=ex.state, **kw)


def _mean_or_nan(x: np.ndarray) -> float:
    return float(np.mean(x)) if len(x) else float("nan")


def _as_label(ex, ref: str) -> tuple[str, int, bool]:
    if isinstance(ex, UsageLabel):
        return ex.task, int(ex.seed), ref in ex.refs
    if isinstance(ex, (tuple, list)) and len(ex) in (2, 3):
        return str(ex[0]), int(ex[1]), bool(ex[2]) if len(ex) == 3 else True
    raise InvalidInputError(f"an example must be UsageLabel or (task, seed[, used]), got {ex!r}")


def _index_splits(api, cfg: dict[str, Any], *, n_eval: int, n_train: int = 500):
    """The index's own (task, seed) splits, re-derived from its stored config."""
    return D.split_pairs(
        api,
        n_train=int(cfg.get("tasks", n_train)),
        n_eval=n_eval,
        seed=int(cfg.get("seed", 0)),
        generated_tasks=cfg.get("generated_tasks"),
        task_names=cfg.get("task_names"),
    )


def rehearsal_pairs(lib, env: str, n: int = 500, *, index: str | None = None) -> list[tuple]:
    """The first ``n`` training instances ``(task, seed)`` of ``env``'s index.

    They are what :func:`fit_option_key` rehearses as negatives; a caller that can tell where a
    new option is used (annexation labels instances by behaviour) labels them and passes them as
    examples with ``rehearse=0``, so that no instance that needs the option is taken for a
    negative. Raises :class:`NotFoundError` when the env has no index yet.
    """
    ri = load_index(lib, env, index=index)
    return list(_index_splits(family(ri.env), ri.config, n_eval=1)["train"][: int(n)])


def _record_keys_role(lib, ref: str, match: dict[str, Any], index: str) -> bool:
    """Record the role :func:`coinciding_role` found for ``ref`` (source ``keys``), unless a
    declared or behaviour role stands; a ``keys`` role that no longer holds is cleared. Returns
    whether a role was written."""
    have = lib.role_records([ref])[ref]
    if have["source"] not in ("name", "keys"):
        return False
    name = ref.rpartition("@")[0]
    if len(lib.versions(name)) > 1:  # a version of a name does what the name does
        match["reason"] = f"a version of {name}: its role is the name's"
        return False
    if match.get("role") is None:
        if have["source"] == "keys" and have["from"] == ref:
            lib.clear_role(ref)
        return False
    evidence = {
        "index": index,
        "with": match["with"],
        "agreement": round(float(match["agreement"]), 4),
        "runner_up": match.get("runner_up"),
        "instances": match["instances"],
    }
    lib.set_role(ref, match["role"], source="keys", evidence=evidence)
    return True


def fit_option_key(
    lib,
    index: str,
    ref: str,
    examples: Iterable[UsageLabel | tuple],
    *,
    epochs: int = 1000,
    seed: int = 0,
    rehearse: int = 500,
    lr: float = 0.05,
    eval_tasks: int = 300,
    balance: float = 0.5,
    top_p: float | None = None,
) -> dict[str, Any]:
    """Fit the key of a (new) option ``ref`` with the query network and all other keys frozen.

    ``examples``: task instances ``(task, seed)`` - the env's default world of that seed, as a
    training run resets to - where the option was used (or
    ``(task, seed, used)`` / :class:`UsageLabel`; an instance given twice is a positive if
    either says so). ``rehearse`` earlier training instances of the index (of tasks with no
    positive, not among the examples) count as negatives (the option was not part of their
    solutions), so that the new key does not crowd the old options out of their top-p sets; a
    caller that labelled them itself (:func:`rehearsal_pairs`) passes ``rehearse=0``. Stores the
    key, adds ``ref`` to the index and records a run. Returns ``old_recall_before`` /
    ``old_recall_after`` (held-out recall of the old needed options at ``top_p``, default the
    index's p, without / with the new key), ``new_recall`` (share of fresh worlds of the
    option's tasks whose retrieved set holds ``ref``), ``new_recall_train`` (the same on its
    positive examples), ``new_false_positive`` (share of held-out instances of other tasks that
    retrieve it) and the mean affinities behind them (``new_affinity_train``,
    ``new_affinity_fresh``, ``new_affinity_other``: independent of p). The positives are also
    recorded as usage labels (:func:`add_usage_labels`), so that a later :func:`fit_index` keeps
    the option.
    """
    try:
        meta, _ = lib.load_index(index)
    except NotFoundError as exc:
        raise NotFoundError(f"no index {index!r} in the library (fit one first)") from exc
    env = meta["env"] if isinstance(meta, dict) else meta.env
    ri = load_index(lib, env, index=index)
    rec = lib.get(ref)
    if rec.env != ri.env:
        raise InvalidInputError(
            f"option {ref} is for env {rec.env!r}, index {index!r} for {ri.env!r}"
        )
    ref = rec.ref
    labels = [_as_label(e, ref) for e in examples]
    if not any(u for _, _, u in labels):
        raise InvalidInputError(f"no example where {ref} was used: nothing to fit its key on")
    api = family(ri.env)
    for t in {t for t, _, _ in labels}:
        D.check_task(api, t)
    seed_everything(seed)
    cfg = ri.config
    splits = _index_splits(api, cfg, n_eval=eval_tasks, n_train=rehearse)
    used: dict[tuple[str, int], bool] = {}
    for t, s_, u in labels:
        used[(t, s_)] = used.get((t, s_), False) or u
    pos_tasks = {t for (t, _), u in used.items() if u}
    # rehearsal negatives: earlier instances of other tasks (on the new option's own tasks its
    # use elsewhere is unknown, not absent)
    reh = [p for p in splits["train"] if p[0] not in pos_tasks and p not in used][:rehearse]
    # the caller's (task, seed) examples are the env's worlds of those seeds (what a training
    # run resets to, where the option's use was seen); rehearsal and held-out instances are
    # the index's own kind (varied if it was fitted on varied instances)
    vary = bool(cfg.get("vary", False))
    own = D.collect(api, list(used), desc="new option")
    old = D.collect(api, reh, desc="rehearsal", vary=vary)
    held = D.collect(api, splits["unseen_seeds"], desc="held-out", vary=vary)
    # fresh worlds of the new option's tasks: does its key generalise beyond its examples?
    # (at most 40 of them, 10 worlds each, when it is used on many tasks)
    fresh_tasks = sorted(pos_tasks)
    if len(fresh_tasks) > 40:
        pick = np.random.default_rng(int(seed)).choice(len(fresh_tasks), 40, replace=False)
        fresh_tasks = [fresh_tasks[i] for i in sorted(pick)]
    fresh_pos = D.collect(
        api,
        [
            (t, D.UNSEEN_SEED_BASE // 2 + 7919 * k + i)
            for k, t in enumerate(fresh_tasks)
            for i in range(10)
        ],
        desc="new option held-out",
    )

    def queries(exs: Sequence[D.Example]) -> np.ndarray:
        return (
            np.stack([ri.query(e.obs, e.goal, e.state) for e in exs])
            if exs
            else np.zeros((0, ri.model_cfg.dim), np.float32)
        )

    q_own, q_old, q_held, q_fresh = queries(own), queries(old), queries(held), queries(fresh_pos)
    y = np.array([float(used[(e.task, e.seed)]) for e in own] + [0.0] * len(old), np.float32)
    q_fit = np.concatenate([q_own, q_old])
    k_new = fit_key(q_fit, y, seed=seed, epochs=epochs, lr=lr, balance=balance)
    # the role it plays: the option whose affinities its own coincide with on these instances
    others = [i for i, r in enumerate(ri.refs) if r != ref]
    closest = (rec.metadata.get("duplicate_check") or {}).get("closest") or []
    match = coinciding_role(
        ri.keys[others],
        [ri.refs[i] for i in others],
        [ri.roles.roles[i] for i in others],
        q_fit,
        k_new,
        closest=closest if isinstance(closest, list) else [],
    )

    old_refs = [r for r in ri.refs if r != ref]
    keep = [i for i, r in enumerate(ri.refs) if r != ref]
    keys_before = ri.keys[keep]
    keys_after = np.concatenate([keys_before, k_new[None]])
    names_before = [ri.names[i] for i in keep]
    names_after = [*names_before, rec.name]
    sel = selection(top_p=top_p) or Selection("top_p", ri.default_top_p)
    from optlib.retrieval.metrics import retrieved_sets
    from optlib.retrieval.topp import sigmoid

    def old_metrics(keys: np.ndarray, names: Sequence[str]) -> dict[str, float]:
        # the planner never names the new option, so its label column is 0: recall of old ones
        return evaluate(q_held @ keys.T, _labels(held, names), sel, _plan_sets(held, names))

    before = old_metrics(keys_before, names_before)
    after = old_metrics(keys_after, names_after)
    j = len(names_before)
    held_sets = retrieved_sets(q_held @ keys_after.T, sel)
    other = [i for i, e in enumerate(held) if e.task not in pos_tasks]
    fresh_sets = retrieved_sets(q_fresh @ keys_after.T, sel)
    pos = [i for i, e in enumerate(own) if used[(e.task, e.seed)]]
    own_sets = retrieved_sets(q_own[pos] @ keys_after.T, sel)
    metrics = {
        "ref": ref,
        "index": index,
        "examples": len(own),
        "positives": len(pos),
        "rehearsal": len(old),
        "old_recall_before": before["recall"],
        "old_recall_after": after["recall"],
        "old_set_before": before["mean_set"],
        "old_set_after": after["mean_set"],
        "new_recall_train": float(np.mean([j in s for s in own_sets])),
        "new_recall": float(np.mean([j in s for s in fresh_sets])) if fresh_sets else float("nan"),
        "new_false_positive": (
            float(np.mean([j in held_sets[i] for i in other])) if other else float("nan")
        ),
        "new_false_positive_tasks": dict(
            Counter(held[i].task for i in other if j in held_sets[i]).most_common(5)
        ),
        "new_affinity_train": _mean_or_nan(sigmoid(q_own[pos] @ k_new)),
        "new_affinity_fresh": _mean_or_nan(sigmoid(q_fresh @ k_new)),
        "new_affinity_other": _mean_or_nan(sigmoid(q_held[other] @ k_new)),
        "top_p": sel.value,
        "role": match,
    }
    weights = ri.model.query_state()
    config = dict(ri.config)
    config["refs"] = [*old_refs, ref]
    with lib.transaction():
        run_id = lib.add_run(
            kind="index-add-key",
            env=ri.env,
            task=None,
            config={"index": index, "ref": ref, "epochs": epochs, "rehearse": rehearse, "lr": lr},
            metrics=metrics,
            seed=seed,
        )
        lib.save_index(
            index,
            env=ri.env,
            dim=ri.model_cfg.dim,
            weights=weights,
            config=config,
            metrics=meta.get("metrics") if isinstance(meta, dict) else None,
            run_id=run_id,
        )
        lib.set_keys(index, {ref: k_new})
        match["recorded"] = _record_keys_role(lib, ref, match, index)
        # the positives become usage labels, so a later full refit keeps retrieving the option
        positives = [UsageLabel(t, s, [ref]) for (t, s), u in used.items() if u]
        add_usage_labels(lib, ri.env, positives, run_id=run_id)
    metrics["run_id"] = run_id
    return metrics
