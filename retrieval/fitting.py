"""An index model fitted and evaluated on task instances in memory (no library): the labels and
inputs of :class:`~optlib.retrieval.data.Example` lists, :func:`fit_model`,
:func:`evaluate_model` and :func:`compare` (our held-out metrics beside the baselines).

:func:`optlib.retrieval.index.fit_index` fits the library's index with them; the experiments
(:mod:`optlib.retrieval.scale`, :mod:`optlib.retrieval.continual`) fit in memory.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from optlib.core.seeding import seed_everything
from optlib.retrieval import data as D
from optlib.retrieval.metrics import (
    baselines,
    calibration,
    evaluate,
    set_metrics,
    top_k_sets,
    varying_share,
)
from optlib.retrieval.model import (
    IndexModel,
    ModelConfig,
    features,
    predict_logits,
    train_bce,
)
from optlib.retrieval.topp import Selection

HIDDEN = (512, 512)
"""QGN hidden widths (512 over 256: unseen Kitchen composites 0.944 -> 0.969 recall)."""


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
    extra: np.ndarray | None = None,
) -> tuple[IndexModel, list[float]]:
    """Train a fresh index model on examples labelled over option ``names`` (no library);
    ``desc`` labels its progress bar of epochs; ``state``: the query also reads the examples'
    state descriptors (where they have them); ``obs=False``: not their observations.
    ``extra``: further label columns [n, m] trained with the rest, their keys the model's last
    ``m`` rows (the gap, :func:`gap_labels`)."""
    seed_everything(seed)
    state = bool(state and train[0].state is not None)
    obs = bool(obs or not state)  # a query reads at least one of them
    x, y = _xy(train, names, state, obs)
    if extra is not None:
        y = np.concatenate([y, np.asarray(extra, np.float32).reshape(len(train), -1)], axis=1)
    cfg = ModelConfig(
        obs_dim=int(train[0].obs.shape[0]) if obs else 0,
        goal_dim=int(train[0].goal.shape[0]),
        dim=int(dim),
        hidden=[int(h) for h in hidden],
        dropout=float(dropout),
        state_dim=int(train[0].state.shape[0]) if state else 0,
    )
    model = IndexModel(cfg, y.shape[1])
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


def gap_labels(examples: Sequence[D.Example], names: Sequence[str]) -> np.ndarray:
    """1 where no plan of the instance lies within ``names`` (the library's options cannot
    solve it: a task the base network is for), else 0 - index training labels, from the
    planner at fit time like every other label of the index."""
    have = set(names)
    return np.array(
        [float(bool(e.plans) and not any(set(p) <= have for p in e.plans)) for e in examples],
        dtype=np.float32,
    )


def split_gap_key(model: IndexModel) -> np.ndarray:
    """Take the last key row off ``model`` (trained as :func:`gap_labels`' column, see
    :func:`fit_model`'s ``extra``) and return it: the index's key of the library's gap, an
    affinity for "something the library's options lack is needed here". It is the prior of a
    key annexed from a base network where the agent has no experience of it
    (:func:`optlib.retrieval.keys.fit_option_key`)."""
    keys = model.keys.detach()
    model.keys = torch.nn.Parameter(keys[:-1].clone())
    return keys[-1].numpy().astype(np.float32).copy()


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
