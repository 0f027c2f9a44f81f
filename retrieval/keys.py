"""A stored index grown by one option: the new option's key fitted with the query network and
every other key frozen (:func:`fit_option_key`; annexation calls it), the index's training
instances it rehearses as negatives (:func:`rehearsal_pairs`), and the role that its key's
affinities say the option plays (recorded in the library).

The continual experiment (:mod:`optlib.retrieval.continual`) fits keys the same way in memory.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.core.seeding import seed_everything
from optlib.envs.catalog import check_task, family
from optlib.retrieval import data as D
from optlib.retrieval.fitting import _labels, _plan_sets, gap_labels
from optlib.retrieval.index import load_index
from optlib.retrieval.metrics import evaluate
from optlib.retrieval.model import fit_key
from optlib.retrieval.roles import coinciding_role
from optlib.retrieval.topp import Selection, selection, sigmoid
from optlib.retrieval.usage import UsageLabel, add_usage_labels

PRIORS = ("none", "gap")
"""What a new key expects on the rehearsed instances: nothing (``none``) or the index's gap."""


def _mean_or_nan(x: np.ndarray) -> float:
    return float(np.mean(x)) if len(x) else float("nan")


def _as_label(ex, ref: str) -> tuple[str, int, bool]:
    if isinstance(ex, UsageLabel):
        return ex.task, int(ex.seed), ref in ex.refs
    if isinstance(ex, (tuple, list)) and len(ex) in (2, 3):
        return str(ex[0]), int(ex[1]), bool(ex[2]) if len(ex) == 3 else True
    raise InvalidInputError(f"an example must be UsageLabel or (task, seed[, used]), got {ex!r}")


def _index_instances(
    api: Any, pairs: Sequence[tuple[str, int]], desc: str, vary: bool
) -> list[D.Example]:
    """LABELS (the index's one exception to "no planner in the loop"): instances of the index's
    own kind, with the planner's recipes, for a key fit's rehearsal negatives and its held-out
    figures. The new option's own examples never come through here: their labels are the
    agent's use of the option, and no planner filters them."""
    return D.collect(api, pairs, desc=desc, vary=vary)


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


def _veto_other_effect(lib, rec, match: dict[str, Any]) -> None:
    """No ``keys`` role with an option whose recorded effect (the state features an annexed
    option changes, ``metadata.effect``) differs from the new option's: keys that coincide
    because both came from a base network in the same place (the gap prior) do not make
    ``clear_wood`` (wood 1 -> 0) an alternative to ``make_plank`` (wood 1 -> 0, plank 0 -> 1)."""
    if match.get("role") is None or "effect" not in rec.metadata:
        return
    other = lib.get(match["with"]).metadata.get("effect")
    if other is not None and sorted(map(tuple, other)) != sorted(
        map(tuple, rec.metadata["effect"])
    ):
        match.update(
            role=None, reason=f"coincides with {match['with']}, whose recorded effect differs"
        )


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
    prior: str = "none",
) -> dict[str, Any]:
    """Fit the key of a (new) option ``ref`` with the query network and all other keys frozen.

    ``examples``: task instances ``(task, seed)`` - the env's default world of that seed, as a
    training run resets to - where the option was used (or
    ``(task, seed, used)`` / :class:`UsageLabel`; an instance given twice is a positive if
    either says so). ``rehearse`` earlier training instances of the index (of tasks with no
    positive, not among the examples) count as negatives (the option was not part of their
    solutions), so that the new key does not crowd the old options out of their top-p sets; a
    caller that labelled them itself (:func:`rehearsal_pairs`) passes ``rehearse=0``.
    ``prior="gap"`` (for an option annexed from a base network: what the library lacked) labels
    the rehearsed instances by the index's gap key instead - positive where the library cannot
    solve them - where the index has one (``gap_prior`` in the result says). Stores the
    key, adds ``ref`` to the index and records a run. Returns ``old_recall_before`` /
    ``old_recall_after`` (held-out recall of the old needed options at ``top_p``, default the
    index's p, without / with the new key), ``new_recall`` (share of fresh worlds of the
    option's tasks whose retrieved set holds ``ref``), ``new_recall_train`` (the same on its
    positive examples), ``new_false_positive`` (share of held-out instances of other tasks that
    retrieve it) and the mean affinities behind them (``new_affinity_train``,
    ``new_affinity_fresh``, ``new_affinity_other``: independent of p). The positives are also
    recorded as usage labels (:func:`~optlib.retrieval.usage.add_usage_labels`), so that a later
    :func:`~optlib.retrieval.index.fit_index` keeps the option.
    """
    if prior not in PRIORS:
        raise InvalidInputError(f"prior must be one of {', '.join(PRIORS)}, got {prior!r}")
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
        check_task(api, t)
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
    own = D.collect(api, list(used), desc="new option", plan=False)  # labels: the agent's use
    old = _index_instances(api, reh, "rehearsal", vary)
    held = _index_instances(api, splits["unseen_seeds"], "held-out", vary)
    # fresh worlds of the new option's tasks: does its key generalise beyond its examples?
    # (at most 40 of them, 10 worlds each, when it is used on many tasks)
    fresh_tasks = sorted(pos_tasks)
    if len(fresh_tasks) > 40:
        pick = np.random.default_rng(int(seed)).choice(len(fresh_tasks), 40, replace=False)
        fresh_tasks = [fresh_tasks[i] for i in sorted(pick)]
    fresh_pos = _index_instances(
        api,
        [
            (t, D.UNSEEN_SEED_BASE // 2 + 7919 * k + i)
            for k, t in enumerate(fresh_tasks)
            for i in range(10)
        ],
        "new option held-out",
        False,
    )

    def queries(exs: Sequence[D.Example]) -> np.ndarray:
        return (
            np.stack([ri.query(e.obs, e.goal, e.state) for e in exs])
            if exs
            else np.zeros((0, ri.model_cfg.dim), np.float32)
        )

    q_own, q_old, q_held, q_fresh = queries(own), queries(old), queries(held), queries(fresh_pos)
    # with the gap prior, where the agent has no experience of it the new option is expected
    # where the library was found lacking (the base network's place), else nowhere
    gap = cfg.get("gap_key") if prior == "gap" else None
    expect = (q_old @ np.asarray(gap, np.float32) > 0) if gap else np.zeros(len(old), bool)
    y = np.array([float(used[(e.task, e.seed)]) for e in own] + [float(p) for p in expect])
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
    _veto_other_effect(lib, rec, match)

    old_refs = [r for r in ri.refs if r != ref]
    keep = [i for i, r in enumerate(ri.refs) if r != ref]
    keys_before = ri.keys[keep]
    keys_after = np.concatenate([keys_before, k_new[None]])
    names_before = [ri.names[i] for i in keep]
    names_after = [*names_before, rec.name]
    sel = selection(top_p=top_p) or Selection("top_p", ri.default_top_p)
    from optlib.retrieval.metrics import retrieved_sets

    def old_metrics(keys: np.ndarray, names: Sequence[str]) -> dict[str, float]:
        # the planner never names the new option, so its label column is 0: recall of old ones
        return evaluate(q_held @ keys.T, _labels(held, names), sel, _plan_sets(held, names))

    before = old_metrics(keys_before, names_before)
    after = old_metrics(keys_after, names_after)
    j = len(names_before)
    held_sets = retrieved_sets(q_held @ keys_after.T, sel)
    other = [i for i, e in enumerate(held) if e.task not in pos_tasks]
    lacking = gap_labels([held[i] for i in other], names_before)
    other_gap = [i for i, g in zip(other, lacking, strict=True) if g > 0.5]
    other_solved = [i for i, g in zip(other, lacking, strict=True) if g <= 0.5]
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
        # evaluation only (the planner's plans of held-out instances): other tasks' instances
        # the library cannot solve, which the gap prior sends the new option to
        "new_hit_gap": (
            float(np.mean([j in held_sets[i] for i in other_gap])) if other_gap else None
        ),
        "new_hit_solved": (
            float(np.mean([j in held_sets[i] for i in other_solved])) if other_solved else None
        ),
        "new_affinity_train": _mean_or_nan(sigmoid(q_own[pos] @ k_new)),
        "new_affinity_fresh": _mean_or_nan(sigmoid(q_fresh @ k_new)),
        "new_affinity_other": _mean_or_nan(sigmoid(q_held[other] @ k_new)),
        "top_p": sel.value,
        "gap_prior": bool(gap),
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
