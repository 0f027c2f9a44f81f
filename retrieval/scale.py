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
from optlib.retrieval.fitting import _io, _xy, evaluate_model, fit_model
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
    count are skipped and listed in ``skipped``; where every size is, nothing is measured:
    refused before the task instances are collected)."""
    if kind not in ("random", "copies"):
        raise InvalidInputError(f"unknown distractor kind {kind!r} (random or copies)")
    if not sizes or any(int(s) < 1 for s in sizes):
        raise InvalidInputError(f"library sizes must be positive integers, got {list(sizes)}")
    api = family(env)
    real = list(api.option_names())
    n_real = len(real)
    if max(int(s) for s in sizes) < n_real:
        raise InvalidInputError(
            f"library sizes: a library of {api.FAMILY} holds its {n_real} options at least, "
            f"got {list(sizes)}"
        )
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


def realistic_minimum(api) -> int:
    """The smallest realistic library of ``api``'s family: its own rows (each option, an older
    version and two annexed copies; a smaller one would cut an option's older version off
    below its current one); another family's options and perturbed copies fill the rest."""
    rows = _realistic_library(api, 0, np.random.default_rng(0))
    return sum(r["env"] == api.FAMILY for r in rows)


def _realistic_library(api, size: int, rng: np.random.Generator) -> list[dict[str, Any]]:
    """The env's options (their current version, 2) plus, per option, an older version (1), two
    copies annexed from different runs (learned options) and perturbed copies, and every
    option of another family. Each row: ``ref``, ``name``, ``env``, ``kind``, a recorded
    evaluation ``success`` and the ground-truth ``role`` (what it does: the option it
    duplicates), which only the measurement reads: the library is never told it."""
    from optlib.envs.catalog import families

    real = list(api.option_names())

    def row(name: str, version: int, role: str, kind: str, lo: float, hi: float, env: str):
        return {
            "ref": f"{name}@{version}",
            "name": name,
            "env": env,
            "role": role,
            "kind": kind,
            "success": float(rng.uniform(lo, hi)),
        }

    fam = api.FAMILY
    rows = [row(n, 2, n, "pre-encoded", 0.9, 1.0, fam) for n in real]
    for n in real:
        rows.append(row(n, 1, n, "older", 0.5, 0.9, fam))
        for run in ("a", "b"):
            rows.append(row(f"{n}.annex-{run}", 1, n, "annexed", 0.8, 1.0, fam))
    # the other family is one of the two built-ins that every install has, so that the
    # library, and the figures, are the same whatever plugins or extras are installed
    others = [f for f in families() if f != fam and f in ("craftworld", "kitchen")]
    for f in others[:1]:
        for n in family(f).option_names():
            rows.append(row(n, 1, f"{f}:{n}", "other-family", 0.9, 1.0, f))
    i = 0
    while len(rows) < size:
        n = real[i % len(real)]
        rows.append(row(f"{n}.perturbed{i:04d}", 1, n, "perturbed", 0.1, 0.7, fam))
        i += 1
    return rows[:size] if size > 0 else rows  # 0: the rows without perturbed copies


def _build_library(rows: list[dict[str, Any]]):
    """An in-memory library holding ``rows`` as options: pre-encoded ones from the families'
    specs (an older version first, then the current one), annexed copies as neural options
    whose metadata records their evaluation as annexation does, perturbed copies as neural
    options with a recorded evaluation. Roles are not recorded: the index has to find them."""
    from optlib.envs.builtins import builtin_specs
    from optlib.library import OptionLibrary

    envs = sorted({r["env"] for r in rows})
    specs = {(e, f["name"]): f for e, f in builtin_specs(envs)}
    lib = OptionLibrary.open(":memory:")
    order = sorted(rows, key=lambda r: int(r["ref"].rpartition("@")[2]))  # versions in order
    with lib.transaction():
        for r in order:
            if r["kind"] in ("pre-encoded", "older", "other-family"):
                fields = dict(specs[(r["env"], r["name"])])
                fields.pop("name")
                rec = lib.add(r["name"], env=r["env"], **fields)
                lib.record_evaluation(rec.ref, r["success"], source="scale-experiment")
            elif r["kind"] == "annexed":
                rec = lib.add(
                    r["name"],
                    env=r["env"],
                    kind="neural",
                    description="annexed from a training run (scale experiment)",
                    tags=["learned"],
                    metadata={"evaluation": {"training_starts": {"success": r["success"]}}},
                )
            else:
                rec = lib.add(
                    r["name"],
                    env=r["env"],
                    kind="neural",
                    description="a learned option (scale experiment)",
                    tags=["learned"],
                )
                lib.record_evaluation(rec.ref, r["success"], source="scale-experiment")
            if rec.ref != r["ref"]:
                raise AssertionError(f"{rec.ref} != {r['ref']}")  # the rows' versions hold
    return lib


def _role_metrics(
    sets: list[list[str]],
    needed_roles: list[set[str]],
    role: dict[str, str],
    best: dict[str, str],
) -> dict[str, float]:
    """Recall over (true) roles, redundant options per set (beyond one per role), preferred
    (share of retrieved roles answered by their most reliable option), set sizes."""
    rec, full, red, pref, size = [], [], [], [], []
    for s, n in zip(sets, needed_roles, strict=True):
        roles = {role[r] for r in s}
        if n:
            rec.append(len(roles & n) / len(n))
            full.append(n <= roles)
        red.append(len(s) - len(roles))
        size.append(len(s))
        pref += [best[r] in s for r in n if r in roles]
    return {
        "recall": float(np.mean(rec)),
        "full_recall": float(np.mean(full)),
        "redundant": float(np.mean(red)),
        "redundant_sets": float(np.mean([x > 0 for x in red])),
        "preferred": float(np.mean(pref)) if pref else float("nan"),
        "mean_set": float(np.mean(size)),
        "mean_needed": float(np.mean([len(n) for n in needed_roles])),
    }


def _grouping(lib, rows: list[dict[str, Any]]) -> dict[str, dict[str, int]]:
    """Per kind: how many options the library put in their true role (``right``), in another
    role (``wrong``) or in a role of their own (``alone``)."""
    recorded = lib.role_records([r["ref"] for r in rows])
    out: dict[str, dict[str, int]] = {}
    for r in rows:
        got = recorded[r["ref"]]["role"]
        truth = r["role"] if r["kind"] != "other-family" else None
        verdict = "right" if got == truth else "alone" if got == r["name"] else "wrong"
        d = out.setdefault(r["kind"], {"right": 0, "wrong": 0, "alone": 0, "by_keys": 0})
        d[verdict] += 1
        d["by_keys"] += recorded[r["ref"]]["source"] == "keys"
    return out


def _known(success: float | None) -> float:
    return -1.0 if success is None else float(success)


def _store_index(lib, name: str, env: str, model: IndexModel, refs: list[str], p: float, **cfg):
    """Store ``model`` as index ``name`` over ``refs`` (what :func:`fit_index` stores)."""
    config = {"model": model.cfg.to_dict(), "refs": refs, "default_top_p": p, **cfg}
    with lib.transaction():
        lib.save_index(name, env=env, dim=model.cfg.dim, weights=model.query_state(), config=config)
        keys = model.keys.detach().numpy().astype(np.float32)
        lib.set_keys(name, {r: keys[i] for i, r in enumerate(refs)})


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
    """Retrieval from a ``size``-option library of near-duplicates (:func:`_realistic_library`,
    held in an in-memory :class:`~optlib.library.OptionLibrary`) on varied instances, every
    retrieved set from :func:`optlib.retrieval.index.retrieve`.

    ``inserted``: the index of the env's own options (fitted jointly), then every other
    option's key fitted on the frozen queries as :func:`optlib.retrieval.model.fit_key` does,
    positive wherever its role is needed (a perturbed copy only where it succeeded, with its
    success rate), one at a time; each new option's role is what the index finds
    (:func:`optlib.retrieval.roles.coinciding_role` over the training instances, recorded as
    :func:`optlib.retrieval.keys.fit_option_key` records it). Measured with ``retrieve``'s one
    option per role (``inserted+roles``, the default) and without (``inserted``, every copy).
    ``trained``: an index fitted jointly over every option, labelled with the option each
    needed role's recorded successes prefer among the library's recorded roles (the others
    never), retrieved the same way. Per split: recall over roles, ``redundant`` options per set
    (beyond one per role), ``preferred`` (share of retrieved roles answered by their most
    reliable option), set sizes; ``grouping``: per kind, options put in their true role, in
    another or alone."""
    from optlib.retrieval.index import retrieve
    from optlib.retrieval.keys import _record_keys_role
    from optlib.retrieval.model import fit_key
    from optlib.retrieval.roles import coinciding_role

    if size < 1 or tasks < 1 or eval_tasks < 1:
        raise InvalidInputError("size, tasks and eval tasks must all be >= 1")
    api = family(env)
    env = api.FAMILY
    if size < (least := realistic_minimum(api)):
        raise InvalidInputError(
            f"a realistic {env} library holds at least {least} options (each option, an older "
            f"version and two annexed copies), not {size}"
        )
    rng = seed_everything(seed)
    rows = _realistic_library(api, size, np.random.default_rng([seed, 7]))
    lib = _build_library(rows)
    true_role = {r["ref"]: r["role"] for r in rows}
    rows_by = {r["ref"]: r for r in rows}
    best: dict[str, str] = {}  # true role -> its most reliable option
    for r in rows:
        if r["role"] not in best or r["success"] > rows_by[best[r["role"]]]["success"]:
            best[r["role"]] = r["ref"]
    splits = D.split_pairs(api, n_train=tasks, n_eval=eval_tasks, seed=seed, generated_tasks=0)
    ex = {k: D.collect(api, v, desc=f"{env} {k}", vary=True) for k, v in splits.items()}
    real = list(api.option_names())
    kw = dict(
        epochs=epochs,
        seed=seed,
        hidden=hidden,
        dropout=0.2,
        weight_decay=0.01,
        state=True,
        obs=False,
    )
    stored = dict(vary=True, tasks=tasks, eval_tasks=eval_tasks, seed=seed, generated_tasks=0)
    eval_splits = ("unseen_seeds", "unseen_combos")

    def needed_roles(exs: list[D.Example]) -> list[set[str]]:
        return [set(e.plans[0]) for e in exs]

    def measure(stage: str, index: str, p: float, dedupe: bool) -> list[dict[str, Any]]:
        out = []
        for split in eval_splits:
            sets = [
                [
                    g.ref
                    for g in retrieve(
                        lib, env, e.task, seed=e.seed, vary=True, index=index, dedupe=dedupe
                    )
                ]
                for e in progress(ex[split], desc=f"{stage} {split}")
            ]
            m = _role_metrics(sets, needed_roles(ex[split]), true_role, best)
            out.append({"stage": stage, "split": split, "top_p": p, **m})
        return out

    # inserted: the env's own options fitted jointly, every other key added on frozen queries
    base, _ = fit_model(ex["train"], real, **kw)
    xv, yv = _xy(ex["val"], real, *_io(base))
    p0, _ = calibrate_top_p(predict_logits(base, xv), yv)
    own = [f"{n}@2" for n in real]
    _store_index(lib, env, env, base, own, p0, **stored)

    @torch.no_grad()
    def queries(exs: list[D.Example]) -> np.ndarray:
        return base.query_net(torch.from_numpy(_xy(exs, real, *_io(base))[0])).numpy()

    q_train = queries(ex["train"])
    role_needed = {r: np.array([r in e.needed for e in ex["train"]]) for r in real}
    keys = np.zeros((size, base.cfg.dim), dtype=np.float32)
    keys[: len(own)] = base.keys.detach().numpy()
    refs_in = list(own)
    roles_in = [lib.roles([r])[r] for r in own]
    for i, r in enumerate(progress(rows, total=len(rows), desc=f"{env} keys")):
        if r["kind"] == "pre-encoded":
            continue
        if r["kind"] == "other-family":
            y = np.zeros(len(q_train), np.float32)
        else:
            y = role_needed[r["role"]].astype(np.float32)
            if r["kind"] == "perturbed":  # used where it worked
                y = y * (rng.random(len(y)) < r["success"])
        k = fit_key(q_train, y, seed=seed + i, epochs=key_epochs)
        n = len(refs_in)
        match = coinciding_role(keys[:n], refs_in, roles_in, q_train, k)
        with lib.transaction():
            lib.set_keys(env, {r["ref"]: k})
            _record_keys_role(lib, r["ref"], match, env)
        keys[n] = k
        refs_in.append(r["ref"])
        roles_in.append(lib.roles([r["ref"]])[r["ref"]])
    grouping = _grouping(lib, rows)
    out_rows = measure("inserted", env, p0, dedupe=False)
    out_rows += measure("inserted+roles", env, p0, dedupe=True)

    # trained: every option in one fit, the option the library's roles and successes prefer
    # for each needed role labelled
    recorded = lib.roles(refs_in)
    succ = lib.success(refs_in)
    pref: dict[str, str] = {}
    for ref in refs_in:
        ro = recorded[ref]
        have = pref.get(ro)
        if have is None or _known(succ[ref]) > _known(succ[have]):
            pref[ro] = ref
    role_of_name = {n: recorded[f"{n}@2"] for n in real}

    def relabel(exs: list[D.Example]) -> list[D.Example]:
        return [
            D.Example(
                e.task,
                e.seed,
                e.obs,
                e.goal,
                [[pref[role_of_name[o]] for o in p] for p in e.plans],
                state=e.state,
            )
            for e in exs
        ]

    joint, _ = fit_model(relabel(ex["train"]), refs_in, **kw)
    xv, yv = _xy(relabel(ex["val"]), refs_in, *_io(joint))
    p1, _ = calibrate_top_p(predict_logits(joint, xv), yv)
    _store_index(lib, f"{env}-joint", env, joint, refs_in, p1, **stored)
    out_rows += measure("trained", f"{env}-joint", p1, dedupe=True)
    kinds = {k: sum(r["kind"] == k for r in rows) for k in REALISTIC_KINDS}
    lib.close()
    return {
        "env": env,
        "size": size,
        "kinds": kinds,
        "tasks": tasks,
        "epochs": epochs,
        "seed": seed,
        "grouping": grouping,
        "rows": out_rows,
    }
