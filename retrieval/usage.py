"""Usage labels: the option sets seen in successful runs of an env's tasks, stored in the library
as extra training labels of the env's index.

The next :func:`optlib.retrieval.index.fit_index` of the env adds them to the planner's labels;
:func:`optlib.retrieval.keys.fit_option_key` records a new option's positives as usage labels, so
that a later full refit keeps the option.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from optlib.core.errors import InvalidInputError
from optlib.envs.catalog import check_task, family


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

    The next :func:`~optlib.retrieval.index.fit_index` of ``env`` adds them to the planner's
    labels (an option in a usage label counts as needed on that task instance). Stored as one
    run row of kind ``retrieval-usage`` (``run_id``: the training run they came from); returns
    its id.
    """
    api = family(env)  # raises NotFoundError for an unknown env
    env = api.FAMILY
    labels = list(labels)
    if not labels:
        raise InvalidInputError("no usage labels given")
    rows = []
    for u in labels:
        if not isinstance(u, UsageLabel):
            raise InvalidInputError(f"a usage label must be a UsageLabel, got {u!r}")
        check_task(api, u.task)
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
    for run in lib.runs(kind=USAGE_RUN_KIND, env=family(env).FAMILY):
        for row in run.config.get("labels", []):
            out.append(UsageLabel(row["task"], int(row["seed"]), list(row["refs"])))
    return out
