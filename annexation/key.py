"""The packaged option's retrieval key: its labels from the agent's successful recorded episodes
(OI-HRL's rule, :func:`experience_labels`) and its fit into the env's index inside annex's
transaction (:func:`_fit_key`, through :func:`optlib.retrieval.keys.fit_option_key`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from optlib.adaptation.experience import load_experience
from optlib.adaptation.neural_option import NeuralOption
from optlib.core.errors import InvalidInputError, NotFoundError


def experience_labels(
    lib: Any,
    env: str,
    option: NeuralOption,
    run_id: int,
    *,
    runs: Sequence[int] | None = None,
) -> tuple[list[tuple[str, int, bool]], dict[str, Any]]:
    """OI-HRL's key labels from the agent's own successful episodes, over ``runs``.

    ``runs``: the runs whose recorded experience is read (a stream: the tasks it has run so
    far; default: every run of ``env`` in the library with a recorded experience, and
    ``run_id``). Each successful recorded episode is one task instance ``(task, env seed)``:
    a **positive** when the option appears in it - chosen by name by the high-level policy, or
    the base network doing its subtask (a handover where its initiation held and whose end
    meets its termination) - else a **negative**. Failed episodes say nothing and are left
    out. Returns the labels and a summary (instances, positives, the tasks by their share).
    """
    from types import SimpleNamespace

    if runs is None:
        runs = [
            r.id for r in lib.runs(env=env) if "experience" in set(r.artifacts) or r.id == run_id
        ]
    ids = list(dict.fromkeys([*(int(r) for r in runs), int(run_id)]))
    rows: list[tuple[str, int, bool]] = []
    per_task: dict[str, list[int]] = {}
    for rid in ids:
        rec = lib.get_run(rid)
        exp = load_experience(lib, rid)
        if exp is None or rec.env != env or rec.task is None:
            continue
        names = [*dict(rec.config).get("options", []), "base"]
        chosen = np.zeros(exp.n_episodes, dtype=bool)
        for k, nm in enumerate(names[:-1]):
            if nm == option.name and k < exp.episode_choices.shape[1]:
                chosen |= exp.episode_choices[:, k] > 0
        did = np.zeros(exp.n_episodes, dtype=bool)
        for h in range(len(exp.handover_obs)):
            e = int(exp.handover_episode[h])
            if did[e] or not exp.episode_success[e]:
                continue
            if option.can_start(SimpleNamespace(obs=exp.handover_obs[h])) and option.should_stop(
                SimpleNamespace(obs=exp.handover_end_obs[h])
            ):
                did[e] = True
        for e in np.flatnonzero(exp.episode_success):
            used = bool(chosen[e] or did[e])
            rows.append((str(rec.task), int(exp.episode_seed[e]), used))
            per_task.setdefault(str(rec.task), []).append(int(used))
    info = {
        "rule": "appears in the agent's successful recorded episodes",
        "runs": ids,
        "instances": len(rows),
        "positives": int(sum(u for _, _, u in rows)),
        "tasks": {t: round(float(np.mean(v)), 3) for t, v in sorted(per_task.items())},
    }
    return rows, info


def _fit_key(
    lib: Any,
    run: Any,
    ref: str,
    usage: Sequence[tuple[str, int, bool]] = (),
    *,
    rehearse: int = 500,
    top_p: float | None = None,
) -> dict[str, Any]:
    """Fit the new option's key into the env's retrieval index (annex calls it inside its
    transaction; the key fit's writes are one of their own).

    The examples are OI-HRL's labels from the agent's experience (:func:`experience_labels`):
    a task instance is a positive where a successful episode has the option (or the base
    network doing its subtask) in it, a negative where a successful episode has not. The
    index's other keys and query network stay fixed
    (:func:`~optlib.retrieval.keys.fit_option_key`); ``rehearse`` of the index's training
    instances of other tasks, where the agent has no experience, are labelled by the gap prior
    (``prior="gap"``: the option was annexed from a base network, so it is expected where the
    library falls short, and not elsewhere).
    ``top_p``: the p at which the fit's retrieval figures are measured (default the index's).
    """
    from optlib.retrieval.keys import fit_option_key

    examples = [tuple(u) for u in usage]
    try:
        lib.load_index(run.env)
    except NotFoundError as exc:  # no index for the env yet: the option is still annexed
        return {"fitted": False, "reason": str(exc)}
    if not any(u for _, _, u in examples):
        return {"fitted": False, "reason": "no successful recorded episode shows the option"}
    seed = int(run.seed or 0)
    metrics = fit_option_key(
        lib, run.env, ref, examples, seed=seed, rehearse=rehearse, top_p=top_p, prior="gap"
    )
    return {"fitted": True, **{k: v for k, v in dict(metrics).items() if not k.startswith("_")}}


def refit_key(
    lib: Any,
    env: str,
    ref: str,
    runs: Sequence[int],
    *,
    seed: int = 0,
    top_p: float | None = None,
    rehearse: int = 500,
) -> dict[str, Any]:
    """Refit an annexed option's key from the agent's successful episodes over ``runs`` (a
    stream's tasks so far, the last one included): OI-HRL's labels (:func:`experience_labels`)
    with the index's gap prior where the agent has no experience, as at annexation. Returns the
    key fit's figures (or why it was not fitted) and the labels' summary (``usage``)."""
    from types import SimpleNamespace

    from optlib.adaptation.neural_option import load_option

    opt = load_option(lib, ref)
    if not isinstance(opt, NeuralOption):
        raise InvalidInputError(f"{ref} is not an annexed (neural) option")
    rows, info = experience_labels(lib, env, opt, int(runs[-1]), runs=runs)
    run = SimpleNamespace(env=env, seed=seed)
    # (fit_option_key's writes are one transaction of their own)
    key = _fit_key(lib, run, lib.get(ref).ref, rows, rehearse=rehearse, top_p=top_p)
    key["usage"] = info
    return key


def refit_keys(
    lib: Any,
    env: str,
    names: Sequence[str],
    runs: Sequence[int],
    *,
    seed: int = 0,
    top_p: float | None = None,
) -> dict[str, Any]:
    """:func:`refit_key` for each of ``names`` (a stream's annexed options that a task was
    offered); per name its labels' share per task and its affinity on its positives after, or
    why it was not refitted."""
    out: dict[str, Any] = {}
    for n in names:
        try:
            k = refit_key(lib, env, n, list(runs), seed=seed, top_p=top_p)
        except (NotFoundError, InvalidInputError) as exc:
            out[n] = {"fitted": False, "reason": str(exc)}
            continue
        keep = ("fitted", "reason", "positives", "examples", "new_affinity_train")
        out[n] = {key: k[key] for key in keep if key in k}
        out[n]["tasks"] = (k.get("usage") or {}).get("tasks", {})
    return out
