"""Diagnostic: what an options-only row scores if its high level plays one order in every world.

Table 2's options-only rows score R_av 0.943 (plank [wood, workshop0]) and 0.944 (bridge [wood,
iron, workshop2]), below the band of the best-return sequences (0.945-0.947 and 0.956-0.960),
which picks the order per world. This plays each order of the row's options (every permutation
that solves the task, teleported) on the same fixed worlds as the optimum columns (seeds
123456..) and reports its mean R_av (the thesis's accounting), its mean discounted return and
its mean primitive steps, beside the per-world best (``adaptation.experiments.teleport_optima``),
and how often (and by how much of the return) another order beats the best single one in a world.
An oracle: it reads no learner. If the best single order scores what the agents score, the
agents have learnt the best policy that ignores the world, and the band needs choices that
depend on where things are.

Usage: python experiments/fixed_orders.py [WORLDS] (default 200). Prints JSON
(docs/experiments.md, "One order for every world").
"""

from __future__ import annotations

import itertools
import json
import sys

import numpy as np

from optlib.adaptation.experiments import OPTIMUM_SEED, teleport_optima
from optlib.envs.catalog import family
from optlib.envs.smdp import SMDPEnv

ROWS = {"plank": ("get_wood", "use_workshop0"), "bridge": ("get_wood", "get_iron", "use_workshop2")}


def play(smdp: SMDPEnv, order: tuple[int, ...], seed: int) -> tuple[float, float, int] | None:
    """R_av's sum, the discounted return and the primitive steps of ``order`` in world
    ``seed``; None if it does not reach the goal."""
    smdp.reset(seed=seed)
    rav, ret, discount, steps = 0.0, 0.0, 1.0, 0
    for i in order:
        _, r, terminated, truncated, info = smdp.step(i)
        rav += float(r)
        ret += discount * float(r)
        discount *= info["discount"]
        steps += int(info["duration"])
        if terminated:
            return (rav, ret, steps) if smdp.state.goal_reached else None
        if truncated:
            return None
    return None


def main() -> None:
    worlds = int(sys.argv[1]) if len(sys.argv) > 1 else 200
    api = family("craftworld")
    report: dict = {"task": list(ROWS), "worlds": worlds, "rows": []}
    for task, names in ROWS.items():
        smdp = SMDPEnv(
            api.make_env(task), [api.make_option(n) for n in names], mode="teleport", base=False
        )
        orders, returns = [], []
        for order in itertools.permutations(range(len(names))):
            played = [play(smdp, order, OPTIMUM_SEED + k) for k in range(worlds)]
            if any(p is None for p in played):
                continue  # not a way to the goal in every world
            rav, ret, steps = (np.array(x, dtype=float) for x in zip(*played, strict=True))
            returns.append(ret)
            orders.append(
                {
                    "order": [names[i] for i in order],
                    "rav": float(rav.mean()),
                    "return": float(ret.mean()),
                    "steps": float(steps.mean()),
                }
            )
        # per world, the better of the orders against the best single one: how often and by
        # how much a per-world choice of order pays
        ret = np.stack(returns)
        best = int(np.argmax(ret.mean(axis=1)))
        gain = ret.max(axis=0) - ret[best]
        report["rows"].append(
            {
                "task": task,
                "options": list(names),
                "orders": orders,
                "best_order_rav": max(o["rav"] for o in orders),
                "worlds_another_order_returns_more": float(np.mean(gain > 1e-12)),
                "mean_return_gain_there": float(gain[gain > 1e-12].mean())
                if (gain > 1e-12).any()
                else 0.0,
                "mean_return_gain": float(gain.mean()),
                "per_world": teleport_optima("craftworld", task, names, worlds),
            }
        )
    print(json.dumps(report))


if __name__ == "__main__":
    main()
