"""Diagnostic: where bridge [wood, workshop2] + base loses its R_av, leg by leg.

Table 2's bridge base row scores R_av 0.94 against the issue's 0.95: its agents end every solved
episode with ``use_workshop2``, whose +1 comes discounted over that option's walk (6.5 steps on
average, docs/experiments.md, "Where bridge's R_av goes"). This splits what follows the agent's
``get_wood`` into what the exhaustive search says each part could have been (an oracle: it reads
the worlds, never the learner), on the row's finished runs (their checkpoints), sampling as in
training, on fixed worlds (seeds 123456..). For the solved episodes whose first ``get_wood``
comes before their iron, from that ``get_wood`` on (``stray_pick_up`` counts those left out
whose iron was walled in and freed by picking up what the goal never needs, which the search
does not do):

* ``after_wood_shortest``: the fastest primitive finish from the state after ``get_wood``;
* ``with_its_iron_shortest``: the same with the iron that the agent went on to pick as the only
  one (the others made stone, which walls as iron does and serves nothing): its choice's cost;
* ``base_steps`` and ``last_leg``: what the base network walked and the option's run after it;
* ``from_handover_shortest``: the fastest finish from where the base network handed over.

So ``base_steps + last_leg - with_its_iron_shortest`` is the walk's own excess (the route to its
iron and the side it took it from), ``with_its_iron_shortest - after_wood_shortest`` the choice of
iron, and ``last_leg - from_handover_shortest`` the option's (its facing turn).

``open_with_get_wood`` counts the episodes whose first decision is ``get_wood`` (the others
give the base network a few steps first).

Usage: python experiments/bridge_legs.py STEPS SEEDS [OUT [SEED_START [KEY=VALUE ...]]]
``OUT`` (default experiments/out/table2) holds a Table 2 run (``optlib experiment table2``); row 6
is trained there first (the default agent, seeds SEED_START.., default 0, with the config
overrides given, as ``--set``) where it is not (as ``--resume``: finished runs are only read).
Prints JSON, per seed and their means (docs/experiments.md).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np

from optlib.adaptation.evaluation import episode_players
from optlib.adaptation.experiments import OPTIMUM_SEED
from optlib.adaptation.trainer import CHECKPOINT, Trainer
from optlib.envs.craftworld.shortest import shortest_steps

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from steps_excess import trained  # noqa: E402  (the sibling script's way to Table 2's runs)

ROW = 6
KEYS = (
    "after_wood_shortest",
    "with_its_iron_shortest",
    "base_steps",
    "last_leg",
    "from_handover_shortest",
)


def remaining(world, max_steps: int) -> int | None:
    """Primitive steps of the fastest finish from ``world`` within ``max_steps`` more (the
    search returns a clock, and the episode's own limit would cut late starts short); None if
    there is none without a pick-up that the goal never needs (the search makes none)."""
    t = shortest_steps(world.copy(observe=False), world.t + max_steps)
    return None if t is None else t - world.t


def legs(trainer: Trainer, seeds: list[int]) -> dict[str, object]:
    """Play one episode per seed; the mean of each of :data:`KEYS` over the episodes that
    qualify (see the module docstring), and how many did."""
    n = min(trainer.config.num_envs, len(seeds))
    envs, obs, ep_id, collector = episode_players(trainer, n, len(seeds), seeds.__getitem__)
    names = [o.name for o in trainer.options] + ["base"]
    wood = [None] * n  # each env's world right after its episode's first get_wood
    first: list[str | None] = [None] * n  # each env's episode's first choice
    opened = 0
    book = envs[0].state.book
    iron, stone = book.index["iron"] + 1, book.index["stone"] + 1  # grid codes: kind + 1
    limit = trainer.api.make_env(trainer.config.task).max_steps
    rows, stray, active = [], 0, np.ones(n, dtype=bool)
    while active.any():
        episode = ep_id.copy()
        before = [envs[i].state.copy() if active[i] else None for i in range(n)]
        d = collector.step(obs, active)
        for i in np.flatnonzero(active):
            choice = names[int(d.choices[i])]
            if first[i] is None:
                first[i] = choice
                opened += choice == "get_wood"
            if choice == "get_wood" and wood[i] is None and not d.ended[i]:
                wood[i] = envs[i].state.copy()
            if choice == "use_workshop2" and wood[i] is not None and d.success[i]:
                start, handover = wood[i], before[i]
                picked = np.argwhere((start.grid == iron) & (handover.grid != iron))
                if len(picked) == 1 and start.inv[iron - 1] == 0:
                    alone = start.copy(observe=False)
                    others = alone.grid == iron
                    others[tuple(picked[0])] = False
                    alone.grid[others] = stone
                    alone._key = None  # the grid changed: its cached bytes go
                    row = (
                        remaining(start, limit),
                        remaining(alone, limit),
                        handover.t - start.t,
                        int(d.durations[i]),
                        remaining(handover, limit),
                    )
                    if None in row:  # its iron was walled in: freed by a stray pick-up
                        stray += 1
                    else:
                        rows.append(row)
            if d.ended[i]:
                wood[i], first[i] = None, None
                active[i] = ep_id[i] != episode[i]
        obs = d.new_obs
    for env in envs:
        env.close()
    means = np.mean(np.asarray(rows, dtype=float), axis=0) if rows else [None] * len(KEYS)
    out: dict[str, object] = {
        "episodes": len(seeds),
        "open_with_get_wood": opened,
        "split": len(rows),
        "stray_pick_up": stray,
    }
    out.update({k: None if v is None else float(v) for k, v in zip(KEYS, means, strict=True)})
    return out


def main() -> None:
    steps, n_seeds = int(sys.argv[1]), int(sys.argv[2])
    out = Path(sys.argv[3] if len(sys.argv) > 3 else "experiments/out/table2")
    start = int(sys.argv[4]) if len(sys.argv) > 4 else 0
    trained([ROW], n_seeds, steps, out, start, sys.argv[5:])
    seeds = [
        OPTIMUM_SEED + k for k in range(int(os.environ.get("OPTLIB_EXPERIMENT_EPISODES", 200)))
    ]
    per_seed = [
        {"seed": s, **legs(Trainer.resume(out / f"row{ROW}" / f"seed{s}" / CHECKPOINT), seeds)}
        for s in range(start, start + n_seeds)
    ]
    mean = {
        k: float(np.mean([p[k] for p in per_seed if p[k] is not None]))
        for k in KEYS
        if any(p[k] is not None for p in per_seed)
    }
    print(json.dumps({"steps": steps, "worlds": len(seeds), "mean": mean, "per_seed": per_seed}))


if __name__ == "__main__":
    main()
