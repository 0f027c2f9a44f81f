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
