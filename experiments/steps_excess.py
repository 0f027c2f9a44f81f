"""Diagnostic: where Table 2's base rows spend their steps beyond the shortest path.

Table 2's steps column (training episodes of the last 10k steps, each beside the shortest path of
its own world) reads 1.4-1.6x on the base rows against the issue's 1.15x. This splits it, on
the rows' finished runs (their checkpoints), on the same fixed worlds (seeds 123456..):

* ``sampled``: the trained agent playing each world once, sampling as in training;
* ``greedy``: the same agent taking its most probable choice and action at every decision;
* ``option_first``: no agent: ``get_wood`` teleported first (as every base row's agent
  starts: its choice counts), then the fastest primitive path from there (an exhaustive search):
  the least any agent that opens with the option can take.

Each figure is the mean primitive length of the solved episodes over the mean shortest path of
the same worlds (``adaptation.paired_shortest``), beside the success rate. ``last``: where the
sampled episodes' R_av goes (its mean, the share of solved episodes that an option ends and that
option run's mean length, which discounts the goal's +1), beside the lowest R_av of the
policies with the best return (``adaptation.experiments.base_return_band``: handing over to an
option as early as a fastest path allows), an oracle column. ``search_ms``: the
milliseconds per world of the primitive search, and of the plainest search that copies the
world at every node (on the first 20 worlds), which it is tested against.

Usage: python experiments/steps_excess.py STEPS SEEDS [OUT]
``OUT`` (default experiments/out/table2) holds a Table 2 run (``optlib experiment table2``);
rows 1, 2 and 6 are trained there first (the default agent) where they are not (as ``--resume``: finished runs are
only read). Prints JSON (docs/experiments.md, "Where the steps go").
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from optlib.adaptation.evaluation import play
from optlib.adaptation.experiments import OPTIMUM_SEED, TABLE2, base_return_band, run_rows
from optlib.adaptation.paired_shortest import paired_steps, shortest_of_starts
from optlib.adaptation.trainer import CHECKPOINT, Trainer
from optlib.envs.catalog import family
from optlib.envs.craftworld.shortest import shortest_steps, shortest_steps_by_copies
from optlib.envs.smdp import SMDPEnv

BASE_ROWS = [1, 2, 6]


def trained(
    numbers: list[int], seeds: int, steps: int, out: Path, seed_start: int = 0, sets=()
) -> list:
    """Table 2's rows ``numbers`` in ``out`` (seeds ``seed_start``..): trained there first where
    they are not (the agent `optlib experiment table2` trains, no flags, or with ``sets`` as its
    ``--set``), finished runs only read (as ``--resume``). The diagnostics' one way to their runs."""
    from optlib.cli.train import config_overrides

    return run_rows(
        "craftworld",
        [TABLE2[n] for n in numbers],
        seeds=seeds,
        steps=steps,
        workers=1,
        out_dir=out,
        numbers=numbers,
        common=config_overrides("default", tuple(sets), "craftworld"),
        seed_start=seed_start,
        resume=True,
    )


def episode_count(default: int) -> int:
    return int(os.environ.get("OPTLIB_EXPERIMENT_EPISODES", default))


def option_first(task: str, option: str, seeds: list[int]) -> list[int | None]:
    """Steps when ``option`` is teleported first and the rest is the fastest primitive path."""
    api = family("craftworld")
    raw = api.make_env(task)
    smdp = SMDPEnv(raw, [api.make_option(option)], mode="teleport", base=True)
    out = []
    for s in seeds:
        smdp.reset(seed=s)
        smdp.step(0)
        out.append(api.shortest_steps(raw, raw.max_steps))
    return out


def ratio(episodes: list[dict], shortest: dict[int, int]) -> dict[str, float | None]:
    """The success rate and, over the solved episodes, their mean primitive ``steps`` and its
    ``ratio`` to the mean shortest path of the same worlds (``shortest`` by seed)."""
    solved = [e for e in episodes if e["success"]]
    if not solved:
        return {"success": 0.0, "ratio": None, "steps": None}
    steps = float(np.mean([e["steps"] for e in solved]))
    best = float(np.mean([shortest[e["seed"]] for e in solved]))
    return {"success": len(solved) / len(episodes), "ratio": steps / best, "steps": steps}


def last_decisions(episodes: list[dict], base_index: int) -> dict[str, float | None]:
    """R_av's mean, and for the solved episodes the share that an option ends and the mean
    length of that last option run."""
    solved = [e for e in episodes if e["success"]]
    by_option = [e["last_steps"] for e in solved if e["last_choice"] != base_index]
    return {
        "rav": float(np.mean([e["rav"] for e in episodes])) if episodes else None,
        "option_ends": len(by_option) / len(solved) if solved else None,
        "option_steps": float(np.mean(by_option)) if by_option else None,
    }


def seed_mean(per_seed: list[dict], kind: str, key: str) -> float | None:
    xs = [p[kind][key] for p in per_seed if p[kind][key] is not None]
    return float(np.mean(xs)) if xs else None


def search_ms(task: str, seeds: list[int]) -> dict[str, float]:
    """Milliseconds per world of each primitive search, on the same worlds."""
    env = family("craftworld").make_env(task)
    out = {}
    for name, search in (("layouts", shortest_steps), ("copies", shortest_steps_by_copies)):
        t0 = time.perf_counter()
        for s in seeds:
            env.reset(seed=s)
            search(env.unwrapped.state, env.max_steps)
        out[name] = 1000 * (time.perf_counter() - t0) / len(seeds)
    return out


def main() -> None:
    steps, seeds = int(sys.argv[1]), int(sys.argv[2])
    out = Path(sys.argv[3] if len(sys.argv) > 3 else "experiments/out/table2")
    done = trained(BASE_ROWS, seeds, steps, out)
    worlds = [OPTIMUM_SEED + k for k in range(episode_count(200))]
    report: dict = {"steps": steps, "seeds": seeds, "worlds": len(worlds), "rows": []}
    for number, (row, results) in zip(BASE_ROWS, done, strict=True):
        window = [
            paired_steps("craftworld", row.task, r.window, out / f"row{number}" / f"seed{k}")
            for k, r in enumerate(results)
        ]
        best = shortest_of_starts("craftworld", row.task, [{"seed": s} for s in worlds])
        shortest = dict(zip(worlds, best, strict=True))
        first = option_first(row.task, "get_wood", worlds)
        per_seed = []
        for seed in range(seeds):
            trainer = Trainer.resume(out / f"row{number}" / f"seed{seed}" / CHECKPOINT)
            sampled = play(trainer, worlds)
            per_seed.append(
                {
                    "sampled": ratio(sampled, shortest),
                    "greedy": ratio(play(trainer, worlds, greedy=True), shortest),
                    "last": last_decisions(sampled, trainer.agent.base_index),
                }
            )
        band = base_return_band("craftworld", row.task, tuple(row.options), len(worlds))

        report["rows"].append(
            {
                "row": number,
                "setting": row.label,
                "training_window": seed_mean([{"w": w} for w in window if w], "w", "ratio"),
                "sampled": seed_mean(per_seed, "sampled", "ratio"),
                "sampled_success": seed_mean(per_seed, "sampled", "success"),
                "greedy": seed_mean(per_seed, "greedy", "ratio"),
                "greedy_success": seed_mean(per_seed, "greedy", "success"),
                "option_first": float(np.mean(first) / np.mean(best)),
                "sampled_rav": seed_mean(per_seed, "last", "rav"),
                "option_ends": seed_mean(per_seed, "last", "option_ends"),
                "option_steps": seed_mean(per_seed, "last", "option_steps"),
                "best_return_rav_low": band["return_rav_low"],
                "search_ms": search_ms(row.task, worlds[:20]),
                "per_seed": per_seed,
            }
        )
    print(json.dumps(report))


if __name__ == "__main__":
    main()
