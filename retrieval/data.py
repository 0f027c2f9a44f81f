"""Training and held-out examples for an index: (task, world seed) -> initial observation, goal
descriptor and the planner's option sequences.

Splits (all disjoint in (task, seed)):

* ``train`` - seen tasks on seeds ``0 .. S-1``;
* ``val`` - seen tasks on fresh seeds (>= 500,000): picks the default p on worlds never trained on;
* ``unseen_seeds`` - seen tasks on fresh seeds (>= 1,000,000): worlds never seen;
* ``unseen_combos`` - (task, seed) pairs held out of the training grid: every task and every seed
  was seen in training, never together (unseen goal/world combinations);
* ``unseen_tasks`` - tasks that no training example has (Kitchen's generated recipe tasks).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from types import ModuleType

import numpy as np

from optlib.core.errors import NotFoundError
from optlib.core.progress import progress
from optlib.envs.catalog import check_task

UNSEEN_SEED_BASE = 1_000_000
GENERATED_PER_NAMED = 20
"""Default draws from a task generator per named task: composite diversity is what lets the
QGN generalise to unseen composites (4x: recall 0.84 on them, 20x: 0.97; docs/retrieval.md)."""
VAL_SEED_BASE = 500_000


@dataclass
class Example:
    """One task instance: what the QGN sees and what the planner says it needs."""

    task: str
    seed: int
    obs: np.ndarray
    goal: np.ndarray
    plans: list[list[str]]
    """Option-name sequences that solve the task from the initial state (first = shortest)."""
    state: np.ndarray | None = None
    """The family's ``state_descriptor`` of the initial state (None where it has none)."""
    extra: set[str] = field(default_factory=set)
    """Further option names used in successful runs (usage labels), beyond the planner's."""

    @property
    def needed(self) -> set[str]:
        """The options of the shortest plan (what retrieval must find), plus usage labels."""
        return (set(self.plans[0]) if self.plans else set()) | self.extra


def make_example(
    api: ModuleType, task: str, seed: int, env=None, *, vary: bool = False, plan: bool = True
) -> Example:
    """Reset ``task`` with ``seed`` and ask the planner what solves it.

    ``vary``: the family's varied instance of that seed (its ``reset_instance`` hook: the agent
    may hold ingredients, part of the task may be done...), so that what is needed depends on
    the initial state; without it (or without the hook), the env's default world.
    ``plan=False``: the planner is not asked (``plans`` is empty): what an agent sees of the
    instance and nothing more - a query at run time, or examples labelled by other means.
    """
    env = env if env is not None else api.make_env(task)
    hook = getattr(api, "reset_instance", None)
    if hook is not None:
        obs = hook(env, int(seed), vary=vary)
    else:
        obs, _ = env.reset(seed=int(seed))
    state = env.unwrapped.state
    plans = [list(p) for p in api.plan(task, state)] if plan else []
    goal = np.asarray(api.goal_descriptor(task), dtype=np.float32)
    desc = getattr(api, "state_descriptor", None)
    sd = None if desc is None else np.asarray(desc(state), dtype=np.float32).ravel()
    return Example(
        task, int(seed), np.asarray(obs, dtype=np.float32).ravel(), goal, plans, state=sd
    )


def collect(
    api: ModuleType,
    pairs: Iterable[tuple[str, int]],
    *,
    desc: str = "examples",
    vary: bool = False,
    plan: bool = True,
) -> list[Example]:
    """Examples for (task, seed) pairs; one env per task is reused across its seeds.

    With the planner (``plan``) an instance it cannot solve is left out; ``plan=False`` keeps
    every instance and asks no planner (examples whose labels come from elsewhere).
    """
    pairs = list(pairs)
    envs: dict[str, object] = {}
    out = []
    for task, seed in progress(pairs, total=len(pairs), desc=desc):
        if task not in envs:
            envs[task] = api.make_env(task)
        ex = make_example(api, task, seed, envs[task], vary=vary, plan=plan)
        if ex.plans or not plan:  # an unsolvable instance teaches nothing about what is needed
            out.append(ex)
    for env in envs.values():
        env.close()
    return out


def task_pool(api: ModuleType, n_generated: int, rng: np.random.Generator) -> list[str]:
    """The env's named tasks plus up to ``n_generated`` generated ones (where it has a generator)."""
    tasks = list(api.task_names())
    gen = getattr(api, "sample_tasks", None)
    if gen is not None and n_generated > 0:
        for t in gen(n_generated, rng):
            if t not in tasks:
                tasks.append(t)
    return tasks


def default_generated(api: ModuleType) -> int:
    """How many generated tasks :func:`split_pairs` draws by default (0 without a generator)."""
    if getattr(api, "sample_tasks", None) is None:
        return 0
    return max(GENERATED_PER_NAMED * len(api.task_names()), 64)


def split_pairs(
    api: ModuleType,
    *,
    n_train: int,
    n_eval: int,
    seed: int,
    combo_holdout: float = 0.2,
    generated_tasks: int | None = None,
    task_names: Sequence[str] | None = None,
) -> dict[str, list[tuple[str, int]]]:
    """Disjoint (task, seed) pairs for the splits described in the module docstring.

    ``generated_tasks``: how many tasks to draw from the env's task generator, if it has one
    (default :data:`GENERATED_PER_NAMED` x the named tasks, duplicates dropped; a quarter of the
    distinct ones are held out as ``unseen_tasks``).
    ``task_names``: only these tasks (no generated ones), e.g. the thesis's six kitchen tasks.
    """
    rng = np.random.default_rng([int(seed), 17])
    has_gen = getattr(api, "sample_tasks", None) is not None
    named = list(api.task_names())
    if not named:
        raise NotFoundError(f"env {api.FAMILY} has no tasks")
    if task_names is not None:
        for t in task_names:
            check_task(api, t)
        named, generated_tasks = list(dict.fromkeys(task_names)), 0
        if not named:
            raise NotFoundError("no tasks given")
    n_gen = default_generated(api) if generated_tasks is None else int(generated_tasks)
    if has_gen and n_gen > 0:
        pool = task_pool(api, n_gen, rng)
        extra = [t for t in pool if t not in named]
        rng.shuffle(extra)
        n_unseen = len(extra) // 4
        unseen_tasks, seen = extra[:n_unseen], named + extra[n_unseen:]
    else:
        unseen_tasks, seen = [], named
    per_task = max(2, int(np.ceil(n_train / (len(seen) * (1 - combo_holdout)))) + 1)
    grid = [(t, s) for t in seen for s in range(per_task)]
    held = rng.random(len(grid)) < combo_holdout
    train_grid = [g for g, h in zip(grid, held, strict=True) if not h]
    combo = [g for g, h in zip(grid, held, strict=True) if h]
    rng.shuffle(train_grid)
    train = train_grid[:n_train]
    rng.shuffle(combo)

    val_order = list(seen)
    rng.shuffle(val_order)

    def fresh(tasks: Sequence[str], n: int, base: int) -> list[tuple[str, int]]:
        return [(tasks[i % len(tasks)], base + i) for i in range(n)]

    out = {
        "train": train,
        "val": fresh(val_order, n_eval, VAL_SEED_BASE + 10 * int(seed) * n_eval),
        "unseen_seeds": fresh(val_order[::-1], n_eval, UNSEEN_SEED_BASE + 10 * int(seed) * n_eval),
        "unseen_combos": combo[:n_eval],
    }
    if unseen_tasks:
        out["unseen_tasks"] = fresh(unseen_tasks, n_eval, 0)
    return out
