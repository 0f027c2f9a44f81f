"""The option index of an env family, stored in the library: fit, load, retrieve.

An index is named after its env family (``"craftworld"``, ``"kitchen"``). Its keys live in the
library's keys table (one row per option ref); the query network's weights, the model shapes and
the calibrated default p live in the library's index record; every fit also records a run row
with its metrics.

>>> from optlib.library import OptionLibrary
>>> lib = OptionLibrary.open("optlib.db")
>>> metrics = fit_index(lib, "craftworld", tasks=2000, epochs=30, seed=0)
>>> for r in retrieve(lib, "craftworld", "bridge", seed=7):
...     print(r.ref, round(r.prob, 3), r.needed)

Beside it: :mod:`optlib.retrieval.query` (a loaded index answering queries),
:mod:`optlib.retrieval.fitting` (the model fitted on task instances in memory),
:mod:`optlib.retrieval.keys` (the index grown by one option's key) and
:mod:`optlib.retrieval.usage` (usage labels, extra training labels).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.core.progress import progress
from optlib.core.version import versions
from optlib.envs.catalog import check_task, family, index_defaults
from optlib.retrieval import data as D
from optlib.retrieval.fitting import (
    HIDDEN,
    _io,
    _needed_cols,
    _xy,
    compare,
    fit_model,
    gap_labels,
    split_gap_key,
)
from optlib.retrieval.metrics import calibrate_top_p, modal_sets
from optlib.retrieval.model import ModelConfig, predict_logits, predict_queries
from optlib.retrieval.query import RetrievalIndex, Retrieved
from optlib.retrieval.topp import Selection, selection
from optlib.retrieval.usage import UsageLabel, usage_labels

FIT_DEFAULTS: dict[str, Any] = {
    "tasks": 4000,
    "epochs": 20,
    "eval_tasks": 500,
    "target_recall": 0.995,
}
"""The fit's budgets where a family declares none of its own (``index_defaults``, the Kitchen's):
measured on CraftWorld, where 4,000 instances reach the retrieval targets on the held-out
splits, and on MiniGrid (fit seed 100: recall 1.0 at set ratio 1.17-1.24; 1,500 instances gave
0.99-1.0 at 1.7-2.0); docs/retrieval.md."""


def fit_defaults(env: str) -> dict[str, Any]:
    """The fit's budgets for ``env``: :data:`FIT_DEFAULTS` with the family's own."""
    return {**FIT_DEFAULTS, **index_defaults(env)}


def _env_key(env: str) -> str:
    api = family(env)  # raises NotFoundError for an unknown env
    return api.FAMILY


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
    retired = lib.retirements()  # every retired ref (few): no resolving of a big index's refs
    if retired.keys() & set(refs):  # out of service since the fit: never offered
        keep = [i for i, r in enumerate(refs) if r not in retired]
        if not keep:
            raise NotFoundError(
                f"every option of index {name!r} is retired (run: optlib index fit --env {env})"
            )
        keys, refs = np.asarray(keys)[keep], [refs[i] for i in keep]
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
    target_recall: float | None = None,
    generated_tasks: int | None = None,
    task_names: Sequence[str] | None = None,
    vary: bool = True,
    state: bool = True,
    obs: bool = False,
    exclude: Sequence[str] = (),
) -> dict[str, Any]:
    """Train the index of ``env`` over the library's options for it and store it.

    ``exclude``: option names left out of the index as if the library lacked them (a stream's
    removed options: no key of theirs exists, and the instances they were needed for are the
    library's gap, :func:`~optlib.retrieval.fitting.gap_labels`).

    ``vary``: the instances are the family's varied ones (its ``reset_instance`` hook), whose
    needed options depend on the initial state, not only on the goal; ``state``: the query
    reads the family's state descriptor of the initial state; ``obs``: and the observation too
    (off by default: beside the descriptor, the 2091 / 680 observation values only add noise,
    see docs/retrieval.md).

    ``tasks`` training (task, seed) instances labelled by the planner and by ``usage`` labels
    (default: those recorded with :func:`~optlib.retrieval.usage.add_usage_labels`); ``epochs`` passes of BCE. The default p is the smallest that reaches
    ``target_recall`` on validation instances. Returns the metrics (also stored in a run row):
    per held-out split ``recall``, ``precision``, ``mean_set``, ``mean_needed``, ``set_ratio``...
    """
    env = _env_key(env)
    api = family(env)
    d = fit_defaults(env)
    tasks = int(tasks if tasks is not None else d["tasks"])
    epochs = int(epochs if epochs is not None else d["epochs"])
    eval_tasks = int(eval_tasks if eval_tasks is not None else d["eval_tasks"])
    if target_recall is None:
        target_recall = float(d["target_recall"])
    if tasks < 1 or epochs < 1 or eval_tasks < 1 or dim < 1:
        raise InvalidInputError("tasks, epochs, eval tasks and dim must all be >= 1")
    name = index or env
    if generated_tasks is None and task_names is None:
        generated_tasks = D.default_generated(api)  # stored resolved: later rehearsal matches
    recs = [r for r in _env_options(lib, env) if r.name not in set(exclude)]
    if not recs:
        raise InvalidInputError(f"every {env} option of the library is excluded from the index")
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

    # the library's gap (instances no plan of which lies within its options) is trained as one
    # more column, where there is one to learn
    y_gap = gap_labels(train, names)
    has_gap = 0 < y_gap.sum() < len(y_gap)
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
        extra=y_gap[:, None] if has_gap else None,
    )
    gap_key = split_gap_key(model) if has_gap else None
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
    metrics["gap"] = _gap_metrics(model, gap_key, float(y_gap.mean()), ex["val"], names)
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
        "excluded": sorted(set(exclude)),
        "gap_key": None if gap_key is None else [float(v) for v in gap_key],
    }
    keys = model.keys.detach().numpy().astype(np.float32)
    with lib.transaction():
        if name in {m["name"] for m in lib.indexes()}:
            # every key is this fit's (options no longer indexed lose theirs), so a new dim
            # replaces the old index whole
            lib.delete_keys(name, lib.keys(name)[0])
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


def _gap_metrics(model, gap_key, train_share: float, val, names) -> dict[str, Any]:
    """How the gap key (:func:`~optlib.retrieval.fitting.split_gap_key`) separates validation
    instances the library cannot solve from those it can (mean affinities, share > 0.5);
    ``train_share``: the training instances' share of the gap."""
    from optlib.retrieval.topp import sigmoid

    out: dict[str, Any] = {"train_share": train_share}
    if gap_key is None or not val:
        return {**out, "fitted": False}
    x, _ = _xy(val, names, *_io(model))
    a = sigmoid(predict_queries(model, x) @ gap_key)
    y = gap_labels(val, names) > 0.5
    out.update(fitted=True, val_share=float(y.mean()))
    if y.any():
        out["affinity_gap"] = float(a[y].mean())
        out["hit_gap"] = float((a[y] > 0.5).mean())
    if (~y).any():
        out["affinity_solved"] = float(a[~y].mean())
        out["hit_solved"] = float((a[~y] > 0.5).mean())
    return out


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
    needed: bool = False,
) -> list[Retrieved]:
    """The options retrieved for ``task`` on the world of ``seed`` (or for a given ``obs``,
    with ``state``, its state descriptor, for an index that reads one).

    One option per role (``dedupe``, the default; :meth:`RetrievalIndex.select`): options that
    do the same thing come back once, as the one with the best recorded success. ``exclude``:
    names or refs never offered (their roles are answered by their other options).

    ``vary``: the family's varied instance of ``seed`` (as the index's instances are, see
    :func:`fit_index`) rather than the env's default world of that seed (what a training env
    resets to). ``needed``: ORACLE column, for inspection (``optlib retrieve``): each option's
    ``needed`` marks whether the planner's shortest plan from the reset state uses it; without
    it (what training and streams call) no planner is asked and ``needed`` is ``None``, as it
    is when ``obs`` is given (the state behind it is unknown).
    """
    sel = selection(top_p=top_p, top_k=top_k, threshold=threshold)  # validate first
    env = _env_key(env)
    api = family(env)
    check_task(api, task)
    idx = load_index(lib, env, index=index)
    kw: dict[str, Any] = {} if sel is None else {sel.mode: sel.value}
    kw.update(dedupe=dedupe, exclude=list(exclude) if not isinstance(exclude, str) else exclude)
    goal = np.asarray(api.goal_descriptor(task), dtype=np.float32)
    if obs is not None:
        return idx.select(obs, goal, state=state, **kw)
    ex = D.make_example(api, task, seed, vary=vary, plan=needed)
    return idx.select(ex.obs, goal, needed=ex.needed if ex.plans else None, state=ex.state, **kw)


def runnable_refs(lib, retrieved: Iterable[Retrieved]) -> list[str]:
    """What a trainer loads for each retrieved option: one of the env's own pre-encoded
    options (kinds ``scripted`` and ``teleport``, which the env builds) by its name, any other
    by its exact ref. By name alone a learned ``drop@2`` would be trained as the shipped
    ``drop``, or as another version than the one retrieved."""
    out = []
    for r in retrieved:
        rec = lib.get(r.ref)
        own = rec.kind in ("scripted", "teleport") and rec.name in family(rec.env).option_names()
        out.append(rec.name if own else r.ref)
    return out
