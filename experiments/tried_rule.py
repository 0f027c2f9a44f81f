"""Diagnostic: how a base network fails on plank, and what ``mask_tried`` stops.

Plays the agents of Table 2's plank [wood] + base row (their checkpoints) on 500 fixed worlds
(seeds 123456..), sampling as in training: with the rules each run trained with and, where it
trained without the tried-actions rule (``masks.tried``), again with it switched on for the
evaluation only. Each failed episode is sorted by its last 20 decisions:

* ``bump_loop``: every one a base-network move that left the observation unchanged, at one cell
  (blocked moves in turn: each turns the agent, whose facing the observation does not show);
* ``few_cells``: the agent stood on at most 3 cells;
* ``other``: anything else (longer cycles, stray pick-ups).

Usage: python experiments/tried_rule.py STEPS SEEDS [OUT]
``OUT`` (default experiments/out/table2) holds a Table 2 run (``optlib experiment table2``); row 1
is trained there first (the default agent) where it is not (as ``--resume``: finished runs are
only read). Prints JSON, per seed and summed (docs/experiments.md, "The tried-actions mask").
"""

from __future__ import annotations

import json
import os
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from optlib.adaptation.evaluation import episode_players
from optlib.adaptation.experiments import OPTIMUM_SEED
from optlib.adaptation.trainer import CHECKPOINT, Trainer

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from steps_excess import trained  # noqa: E402  (the sibling script's way to Table 2's runs)

LAST = 20
ROW = 1


def kind(steps: list[tuple[tuple[int, int], bool]]) -> str:
    """``steps``: (cell, a base move that left the observation unchanged) of the last decisions."""
    tail = steps[-LAST:]
    if len(tail) == LAST and all(bump for _, bump in tail) and len({c for c, _ in tail}) == 1:
        return "bump_loop"
    return "few_cells" if len({c for c, _ in tail}) <= 3 else "other"


def failures(trainer: Trainer, seeds: list[int]) -> dict[str, object]:
    """Play one episode per seed; success count and the failed episodes by :func:`kind`."""
    n = min(trainer.config.num_envs, len(seeds))
    envs, obs, ep_id, collector = episode_players(trainer, n, len(seeds), seeds.__getitem__)
    active = np.ones(n, dtype=bool)
    steps: list[list[tuple[tuple[int, int], bool]]] = [[] for _ in range(n)]
    solved, kinds = 0, Counter()
    while active.any():
        episode = ep_id.copy()
        cells = [(envs[i].state.y, envs[i].state.x) for i in range(n)]
        d = collector.step(obs, active)
        for i in np.flatnonzero(active):
            base = d.base_actions[i] >= 0 and d.base_actions[i] < 4  # a move of the base network
            bump = bool(base and np.array_equal(obs[i], d.end_obs[i]))
            steps[i].append((cells[i], bump))
            if d.ended[i]:
                if d.success[i]:
                    solved += 1
                else:
                    kinds[kind(steps[i])] += 1
                steps[i] = []
                active[i] = ep_id[i] != episode[i]
        obs = d.new_obs
    for env in envs:
        env.close()
    return {"episodes": len(seeds), "solved": solved, "failed": dict(sorted(kinds.items()))}


def main() -> None:
    steps, n_seeds = int(sys.argv[1]), int(sys.argv[2])
    out = Path(sys.argv[3] if len(sys.argv) > 3 else "experiments/out/table2")
    trained([ROW], n_seeds, steps, out)
    seeds = [
        OPTIMUM_SEED + k for k in range(int(os.environ.get("OPTLIB_EXPERIMENT_EPISODES", 500)))
    ]
    report: dict[str, object] = {"steps": steps, "worlds": len(seeds), "per_seed": []}
    total: dict[str, Counter] = {}
    for seed in range(n_seeds):
        trainer = Trainer.resume(out / f"row{ROW}" / f"seed{seed}" / CHECKPOINT)
        one = {"seed": seed, "as_trained": failures(trainer, seeds)}
        if trainer.noop is not None and not trainer.noop.tried_rule:
            trainer.noop.tried_rule = True  # evaluation only: fresh() copies the rules
            one["with_tried"] = failures(trainer, seeds)
        report["per_seed"].append(one)
        for key in ("as_trained", "with_tried"):
            if key in one:
                c = total.setdefault(key, Counter())
                c["solved"] += one[key]["solved"]
                c.update(one[key]["failed"])
    report["total"] = {k: dict(v) for k, v in total.items()}
    print(json.dumps(report))


if __name__ == "__main__":
    main()
