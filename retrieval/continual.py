"""Continual key fitting: options added one at a time, each new key fitted on the frozen query
network with every other key kept, and the held-out recall of the earlier options measured
after each addition (the curve of docs/retrieval.md).

Option ``k`` (k = 1 .. additions) stands for a learned option of task ``t_k`` (the seen tasks in
turn, so every task gets several): it is used on that task's training instances (positives;
at most ``positives`` of them) and not on rehearsed training instances of the other tasks
(negatives), as :func:`optlib.retrieval.keys.fit_option_key` fits one. Its key is the same
logistic regression on frozen queries. Measured after every addition, on held-out instances
(unseen seeds) of the earlier tasks, at the base index's calibrated p: the old options' recall
and the mean set, the new options' recall on their own tasks and how often they are retrieved
elsewhere. In memory: no library is touched.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from optlib.core.errors import InvalidInputError
from optlib.core.progress import progress
from optlib.envs.catalog import family
from optlib.retrieval import data as D
from optlib.retrieval.fitting import _io, _xy, fit_model
from optlib.retrieval.metrics import calibrate_top_p, retrieved_sets
from optlib.retrieval.model import fit_key, predict_logits
from optlib.retrieval.topp import Selection


def continual_experiment(
    env: str,
    *,
    additions: int = 100,
    tasks: int = 2000,
    epochs: int = 20,
    eval_tasks: int = 300,
    seed: int = 0,
    positives: int = 30,
    rehearse: int = 500,
    key_epochs: int = 300,
    hidden: tuple[int, ...] = (256, 256),
) -> dict[str, Any]:
    """Rows ``{added, old_recall, old_full_recall, old_mean_set, new_recall, new_false_positive}``
    for 0 .. ``additions`` added options (module docstring); the base index is fitted as
    :func:`fit_index` does (varied instances, the state descriptor), with a lighter budget."""
    if additions < 1 or tasks < 1 or eval_tasks < 1 or positives < 1:
        raise InvalidInputError("additions, tasks, eval tasks and positives must all be >= 1")
    api = family(env)
    names = list(api.option_names())
    splits = D.split_pairs(api, n_train=tasks, n_eval=eval_tasks, seed=seed, generated_tasks=0)
    ex = {
        k: D.collect(api, splits[k], desc=f"{api.FAMILY} {k}", vary=True)
        for k in ("train", "val", "unseen_seeds")
    }
    model, _ = fit_model(
        ex["train"],
        names,
        epochs=epochs,
        seed=seed,
        hidden=hidden,
        dropout=0.2,
        weight_decay=0.01,
        state=True,
        obs=False,
        desc=f"{env} epochs",
    )
    flags = _io(model)
    xv, yv = _xy(ex["val"], names, *flags)
    p, _ = calibrate_top_p(predict_logits(model, xv), yv)
    sel = Selection("top_p", p)

    @torch.no_grad()
    def queries(exs: list[D.Example]) -> np.ndarray:
        return model.query_net(torch.from_numpy(_xy(exs, names, *flags)[0])).numpy()

    q_train, q_held = queries(ex["train"]), queries(ex["unseen_seeds"])
    held_tasks = np.array([e.task for e in ex["unseen_seeds"]])
    train_tasks = np.array([e.task for e in ex["train"]])
    y_held = _xy(ex["unseen_seeds"], names, *flags)[1]
    needed = [set(np.flatnonzero(r > 0.5).tolist()) for r in y_held]
    keys = model.keys.detach().numpy().astype(np.float32)
    n_old = keys.shape[0]
    order = sorted(set(train_tasks.tolist()))
    rng = np.random.default_rng(int(seed))
    new_task: list[str] = []
    rows: list[dict[str, Any]] = []

    def measure(added: int) -> None:
        sets = retrieved_sets(q_held @ keys.T, sel)
        rec = [len(s & n) / len(n) for s, n in zip(sets, needed, strict=True) if n]
        full = [n <= s for s, n in zip(sets, needed, strict=True)]
        hit, miss = [], []
        for j, t in enumerate(new_task):
            col = n_old + j
            own = held_tasks == t
            hit += [col in sets[i] for i in np.flatnonzero(own)]
            miss += [col in sets[i] for i in np.flatnonzero(~own)]
        rows.append(
            {
                "added": added,
                "options": int(keys.shape[0]),
                "old_recall": float(np.mean(rec)),
                "old_full_recall": float(np.mean(full)),
                "old_mean_set": float(np.mean([len(s & set(range(n_old))) for s in sets])),
                "mean_set": float(np.mean([len(s) for s in sets])),
                "new_recall": float(np.mean(hit)) if hit else float("nan"),
                "new_false_positive": float(np.mean(miss)) if miss else float("nan"),
            }
        )

    measure(0)
    for k in progress(range(additions), total=additions, desc=f"{env} additions"):
        t = order[k % len(order)]
        pos = np.flatnonzero(train_tasks == t)[:positives]
        others = np.flatnonzero(train_tasks != t)
        neg = rng.choice(others, size=min(rehearse, len(others)), replace=False)
        q = np.concatenate([q_train[pos], q_train[neg]])
        y = np.concatenate([np.ones(len(pos)), np.zeros(len(neg))]).astype(np.float32)
        keys = np.concatenate([keys, fit_key(q, y, seed=seed + k, epochs=key_epochs)[None]])
        new_task.append(t)
        measure(k + 1)
    return {
        "env": api.FAMILY,
        "additions": additions,
        "tasks": tasks,
        "epochs": epochs,
        "eval_tasks": eval_tasks,
        "seed": seed,
        "top_p": p,
        "positives": positives,
        "rehearse": rehearse,
        "rows": rows,
    }


def plot_curves(results: list[dict[str, Any]], path: str) -> None:
    """Held-out recall of the earlier options (and the new ones') against options added."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=120)
    for res in results:
        added = [r["added"] for r in res["rows"]]
        ax.plot(
            added, [r["old_recall"] for r in res["rows"]], label=f"{res['env']}: earlier options"
        )
        ax.plot(
            added[1:],
            [r["new_recall"] for r in res["rows"][1:]],
            linestyle="--",
            label=f"{res['env']}: added options (own tasks)",
        )
    ax.axhline(0.98, color="grey", linewidth=0.8, linestyle=":")
    right = ax.twinx()  # what the growing library costs: the retrieved set
    for res in results:
        right.plot(
            [r["added"] for r in res["rows"]],
            [r["mean_set"] for r in res["rows"]],
            color="tab:green",
            linewidth=0.9,
            label=f"{res['env']}: mean retrieved set (right)",
        )
    right.set_ylabel("mean retrieved set")
    right.legend(fontsize=8, loc="lower right")
    ax.set_xlabel("options added (each key fitted, the rest frozen)")
    ax.set_ylabel("held-out recall")
    ax.set_ylim(0.0, 1.02)
    ax.legend(fontsize=8, loc="lower left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
