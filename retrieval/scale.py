"""Distractors: does the index still retrieve the needed options from a much bigger library?

The library of an env is padded with distractor options that no task needs (the planner never
uses them), up to a given size, and the index is trained and measured on the same held-out
splits as :func:`optlib.retrieval.index.fit_index`. Two kinds:

* ``random`` - distractors with random initial keys, trained jointly with the real options;
* ``copies`` - perturbed copies of the real options: distractor ``j`` starts from the trained key
  of real option ``j mod n`` plus Gaussian noise (30% of the key's norm), i.e. a near duplicate.
  Reported twice: ``inserted`` (copies put into the trained index as they are, no refit: a stress
  test of top-p against near-duplicates) and ``trained`` (the index fine-tuned with the copies as
  negatives, starting from the trained model).

Everything runs in memory; no library file is touched.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from optlib.core.errors import InvalidInputError
from optlib.core.progress import progress
from optlib.core.seeding import seed_everything
from optlib.envs.catalog import family
from optlib.retrieval import data as D
from optlib.retrieval.index import _io, _xy, evaluate_model, fit_model
from optlib.retrieval.metrics import calibrate_top_p, retrieved_sets
from optlib.retrieval.model import IndexModel, predict_logits, train_bce
from optlib.retrieval.topp import Selection

EVAL_SPLITS = ("unseen_seeds", "unseen_combos", "unseen_tasks")


def _measure(
    model: IndexModel, ex: dict[str, list[D.Example]], names: Sequence[str], n_real: int
) -> list[dict[str, Any]]:
    xv, yv = _xy(ex["val"], names, *_io(model))
    p, _ = calibrate_top_p(predict_logits(model, xv), yv)
    sel = Selection("top_p", p)
    rows = []
    for split in EVAL_SPLITS:
        if not ex.get(split):
            continue
        m = evaluate_model(model, ex[split], names, sel)
        x, _ = _xy(ex[split], names, *_io(model))
        sets = retrieved_sets(predict_logits(model, x), sel)
        m["distractors_retrieved"] = float(np.mean([sum(i >= n_real for i in s) for s in sets]))
        rows.append({"split": split, "top_p": p, **m})
    return rows


def scale_experiment(
    env: str,
    *,
    sizes: Sequence[int] = (15, 100, 1000),
    kind: str = "random",
    tasks: int = 2000,
    epochs: int = 20,
    eval_tasks: int = 300,
    seed: int = 0,
    dropout: float = 0.2,
    weight_decay: float = 0.01,
    noise: float = 0.3,
    lr: float = 3e-3,
    batch_size: int = 32,
    hidden: Sequence[int] = (256, 256),
    generated_per_named: int = 4,
) -> dict[str, Any]:
    """Rows of held-out recall / set size per library size (sizes below the env's own option
    count are skipped and listed in ``skipped``)."""
    if kind not in ("random", "copies"):
        raise InvalidInputError(f"unknown distractor kind {kind!r} (random or copies)")
    if not sizes or any(int(s) < 1 for s in sizes):
        raise InvalidInputError(f"library sizes must be positive integers, got {list(sizes)}")
    api = family(env)
    real = list(api.option_names())
    n_real = len(real)
    # a lighter model and task pool than fit_index's defaults: this measures distractors
    n_gen = generated_per_named * len(api.task_names()) if hasattr(api, "sample_tasks") else 0
    splits = D.split_pairs(
        api, n_train=tasks, n_eval=eval_tasks, seed=seed, generated_tasks=max(n_gen, 0)
    )
    ex = {k: D.collect(api, v, desc=f"{api.FAMILY} {k}") for k, v in splits.items()}
    kw = dict(
        dropout=dropout, weight_decay=weight_decay, lr=lr, batch_size=batch_size, hidden=hidden
    )
    rows: list[dict[str, Any]] = []
    skipped = [int(s) for s in sizes if int(s) < n_real]
    base = None
    for size in sorted({int(s) for s in sizes if int(s) >= n_real}):
        n_d = size - n_real
        if kind == "random" or n_d == 0:
            names = real + [f"distractor_{j:05d}" for j in range(n_d)]
            model, _ = fit_model(ex["train"], names, epochs=epochs, seed=seed, **kw)
            if n_d == 0:
                base = model
            for r in _measure(model, ex, names, n_real):
                rows.append(
                    {"size": size, "distractors": n_d, "kind": kind, "stage": "trained", **r}
                )
            continue
        if base is None:
            base, _ = fit_model(ex["train"], real, epochs=epochs, seed=seed, **kw)
        rng = seed_everything(seed + size)
        src = np.arange(n_d) % n_real
        k_real = base.keys.detach().numpy()
        scale = (
            noise * np.linalg.norm(k_real[src], axis=1, keepdims=True) / np.sqrt(k_real.shape[1])
        )
        copies = (
            k_real[src] + rng.standard_normal((n_d, k_real.shape[1])).astype(np.float32) * scale
        )
        names = real + [f"{real[r]}~copy{j:05d}" for j, r in enumerate(src)]
        model = IndexModel(base.cfg, size)
        model.load_query_state(base.query_state())
        with torch.no_grad():
            model.keys.copy_(torch.from_numpy(np.concatenate([k_real, copies]).astype(np.float32)))
        for r in _measure(model, ex, names, n_real):
            rows.append({"size": size, "distractors": n_d, "kind": kind, "stage": "inserted", **r})
        x, y = _xy(ex["train"], names, *_io(model))
        train_bce(
            model,
            x,
            y,
            epochs=epochs,
            seed=seed,
            weight_decay=weight_decay,
            lr=lr,
            batch_size=batch_size,
        )
        for r in _measure(model, ex, names, n_real):
            rows.append({"size": size, "distractors": n_d, "kind": kind, "stage": "trained", **r})
    return {
        "env": api.FAMILY,
        "kind": kind,
        "options": n_real,
        "tasks": tasks,
        "epochs": epochs,
        "seed": seed,
        "skipped": skipped,
        "rows": rows,
    }


# -- a realistic 1,000-option library -----------------------------------------------------------
REALISTIC_KINDS = ("pre-encoded", "older", "annexed", "perturbed", "other-family")


def _realistic_library(api, size: int, rng: np.random.Generator) -> list[dict[str, Any]]:
    """The env's options plus, per option, an older version, two copies annexed from different
    runs (learned options) and perturbed copies, and every option of another family; each
    with a role (what it does: the option it duplicates) and a recorded evaluation success."""
    from optlib.envs.catalog import families

    real = list(api.option_names())
    rows = [
        {"name": n, "role": n, "kind": "pre-encoded", "success": float(rng.uniform(0.9, 1.0))}
        for n in real
    ]
    for n in real:
        rows.append(
            {
                "name": f"{n}@old",
                "role": n,
                "kind": "older",
                "success": float(rng.uniform(0.5, 0.9)),
            }
        )
        for run in ("a", "b"):
            rows.append(
                {
                    "name": f"{n}~annex-{run}",
                    "role": n,
                    "kind": "annexed",
                    "success": float(rng.uniform(0.8, 1.0)),
                }
            )
    others = [f for f in families() if f != api.FAMILY and f in ("craftworld", "kitchen")]
    for f in others[:1]:
        for n in family(f).option_names():
            rows.append(
                {
                    "name": f"{f}:{n}",
                    "role": f"{f}:{n}",
                    "kind": "other-family",
                    "success": float(rng.uniform(0.9, 1.0)),
                }
            )
    i = 0
    while len(rows) < size:
        n = real[i % len(real)]
        rows.append(
            {
                "name": f"{n}~perturbed{i:04d}",
                "role": n,
                "kind": "perturbed",
                "success": float(rng.uniform(0.1, 0.7)),
            }
        )
        i += 1
    return rows[:size]


def _role_metrics(
    sets: list[set[int]],
    needed_roles: list[set[str]],
    rows: list[dict[str, Any]],
    best: dict[str, int],
) -> dict[str, float]:
    rec, red, pref, size = [], [], [], []
    for s, n in zip(sets, needed_roles, strict=True):
        roles = {rows[i]["role"] for i in s}
        if n:
            rec.append(len(roles & n) / len(n))
        red.append(len(s) - len(roles))
        size.append(len(s))
        got = [r for r in n if r in roles]
        pref += [best[r] in s for r in got]
    return {
        "recall": float(np.mean(rec)),
        "redundant": float(np.mean(red)),
        "preferred": float(np.mean(pref)) if pref else float("nan"),
        "mean_set": float(np.mean(size)),
        "mean_needed": float(np.mean([len(n) for n in needed_roles])),
    }


def dedupe(idx: Sequence[int], roles: Sequence[str], success: Sequence[float]) -> set[int]:
    """One option per role among retrieved options ``idx``: the one with the best recorded
    evaluation success (ties: the earlier index)."""
    keep: dict[str, int] = {}
    for i in sorted(idx):
        r = roles[i]
        if r not in keep or success[i] > success[keep[r]]:
            keep[r] = i
    return set(keep.values())


def realistic_experiment(
    env: str,
    *,
    size: int = 1000,
    tasks: int = 2000,
    epochs: int = 20,
    eval_tasks: int = 300,
    seed: int = 0,
    hidden: Sequence[int] = (256, 256),
    key_epochs: int = 200,
) -> dict[str, Any]:
    """Retrieval from a ``size``-option library of near-duplicates (:func:`_realistic_library`)
    on varied instances. ``trained``: the index fitted over every option, labelled with the
    most reliable option of each needed role (the others never); ``inserted``: an index of the
    env's own options, every other option's key then fitted on the frozen queries as
    :func:`optlib.retrieval.model.fit_key` does, positive wherever its role is needed (a
    perturbed copy only where it succeeded, with its success rate), and the retrieved set taken
    as is and after :func:`dedupe`. Per split: recall over roles, ``redundant`` options per set
    (beyond one per role), ``preferred`` (share of retrieved roles whose most reliable option
    is in the set), set sizes."""
    from optlib.retrieval.model import fit_key

    if size < 1 or tasks < 1 or eval_tasks < 1:
        raise InvalidInputError("size, tasks and eval tasks must all be >= 1")
    api = family(env)
    rng = seed_everything(seed)
    rows = _realistic_library(api, size, np.random.default_rng([seed, 7]))
    names = [r["name"] for r in rows]
    roles = [r["role"] for r in rows]
    success = [r["success"] for r in rows]
    best: dict[str, int] = {}
    for i, r in enumerate(rows):
        if r["role"] not in best or r["success"] > rows[best[r["role"]]]["success"]:
            best[r["role"]] = i
    preferred_names = [names[best[r]] for r in api.option_names()]
    splits = D.split_pairs(api, n_train=tasks, n_eval=eval_tasks, seed=seed, generated_tasks=0)
    ex = {k: D.collect(api, v, desc=f"{api.FAMILY} {k}", vary=True) for k, v in splits.items()}
    role_of_real = dict(zip(api.option_names(), preferred_names, strict=True))

    def relabel(exs: list[D.Example]) -> list[D.Example]:
        # the planner names roles; the preferred option of each needed role is the label
        out = []
        for e in exs:
            plans = [[role_of_real[o] for o in p] for p in e.plans]
            out.append(D.Example(e.task, e.seed, e.obs, e.goal, plans, state=e.state))
        return out

    def needed_roles(exs: list[D.Example]) -> list[set[str]]:
        return [set(e.plans[0]) for e in exs]

    out_rows: list[dict[str, Any]] = []
    # trained: every option in the fit, the preferred ones labelled
    kw = dict(
        epochs=epochs,
        seed=seed,
        hidden=hidden,
        dropout=0.2,
        weight_decay=0.01,
        state=True,
        obs=False,
    )
    model, _ = fit_model(relabel(ex["train"]), names, **kw)
    xv, yv = _xy(relabel(ex["val"]), names, *_io(model))
    p, _ = calibrate_top_p(predict_logits(model, xv), yv)
    for split in ("unseen_seeds", "unseen_combos"):
        x, _ = _xy(ex[split], names, *_io(model))
        sets = retrieved_sets(predict_logits(model, x), Selection("top_p", p))
        m = _role_metrics(sets, needed_roles(ex[split]), rows, best)
        out_rows.append({"stage": "trained", "split": split, "top_p": p, **m})
    # inserted: the env's own options fitted, every other key added on the frozen queries
    real = list(api.option_names())
    base, _ = fit_model(ex["train"], real, **kw)
    xv, yv = _xy(ex["val"], real, *_io(base))
    p0, _ = calibrate_top_p(predict_logits(base, xv), yv)

    @torch.no_grad()
    def queries(exs: list[D.Example]) -> np.ndarray:
        return base.query_net(torch.from_numpy(_xy(exs, real, *_io(base))[0])).numpy()

    q_train = queries(ex["train"])
    role_needed = {r: np.array([r in e.needed for e in ex["train"]]) for r in real}
    keys = np.zeros((size, base.cfg.dim), dtype=np.float32)
    k_real = base.keys.detach().numpy()
    pos = {n: j for j, n in enumerate(real)}
    for i, r in enumerate(progress(rows, total=len(rows), desc=f"{env} keys")):
        if r["kind"] == "pre-encoded":
            keys[i] = k_real[pos[r["name"]]]
            continue
        if r["kind"] == "other-family":
            y = np.zeros(len(q_train), np.float32)
        else:
            y = role_needed[r["role"]].astype(np.float32)
            if r["kind"] == "perturbed":  # used where it worked
                y = y * (rng.random(len(y)) < r["success"])
        keys[i] = fit_key(q_train, y, seed=seed + i, epochs=key_epochs)
    for split in ("unseen_seeds", "unseen_combos"):
        q = queries(ex[split])
        sets = retrieved_sets(q @ keys.T, Selection("top_p", p0))
        nr = needed_roles(ex[split])
        m = _role_metrics(sets, nr, rows, best)
        out_rows.append({"stage": "inserted", "split": split, "top_p": p0, **m})
        dd = [dedupe(sorted(s), roles, success) for s in sets]
        m = _role_metrics(dd, nr, rows, best)
        out_rows.append({"stage": "inserted+dedupe", "split": split, "top_p": p0, **m})
    kinds = {k: sum(r["kind"] == k for r in rows) for k in REALISTIC_KINDS}
    return {
        "env": api.FAMILY,
        "size": size,
        "kinds": kinds,
        "tasks": tasks,
        "epochs": epochs,
        "seed": seed,
        "rows": out_rows,
    }
