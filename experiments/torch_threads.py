"""One seed of the default agent on one torch thread and on two: the same run, and how fast.

A single Table 2 base row runs its five seeds in three rounds on the two cores, the last seed
alone, so the second core is idle for a third of the row. Giving that seed two torch threads
would use it, if the run stays the same and gets faster. This trains plank [wood] + base (the
default agent, ``run.threads`` = 1 and 2) for STEPS steps in a fresh process per turn, the two
taking turns TURNS times, and reports each turn's seconds and the digests of the final weights
and of the episodes: whether each thread count repeats its own run, and whether the two give
the same weights (bit for bit) and the same episodes.

Usage: python experiments/torch_threads.py STEPS TURNS
Prints JSON (docs/experiments.md, "Seeds 0-4: every row, on the fused hierarchical agent").
"""

from __future__ import annotations

import json
import subprocess
import sys

MEASURE = r"""
import hashlib, json, sys, time
import optlib
import torch
from optlib.adaptation.config import DEFAULT_PRESET, for_env, preset
from optlib.adaptation.trainer import Trainer

steps, threads = int(sys.argv[1]), int(sys.argv[2])
torch.set_num_threads(threads)
cfg = for_env("craftworld", task="plank", options=["get_wood"], base=True, total_steps=steps,
              eval_episodes=0, log_every=steps, checkpoint_every=0, threads=threads,
              **preset(DEFAULT_PRESET, "craftworld"))
trainer = Trainer(cfg)
t0 = time.perf_counter()
trainer.run()
seconds = time.perf_counter() - t0
weights = hashlib.sha256()
for net in (trainer.agent.high_actor, trainer.agent.high_critic,
            trainer.agent.base_actor, trainer.agent.base_critic):
    for _, v in sorted(net.state_dict().items()):
        weights.update(v.numpy().tobytes())
episodes = hashlib.sha256(json.dumps(trainer.episodes).encode()).hexdigest()[:12]
print(json.dumps({"seconds": seconds, "weights": weights.hexdigest()[:12],
                  "episodes": episodes, "n_episodes": len(trainer.episodes)}))
"""


def main() -> None:
    steps, turns = int(sys.argv[1]), int(sys.argv[2])
    runs: dict[str, list[dict]] = {"1": [], "2": []}
    for _ in range(turns):
        for threads in runs:
            out = subprocess.run(
                [sys.executable, "-c", MEASURE, str(steps), threads],
                capture_output=True,
                text=True,
                check=True,
            )
            runs[threads].append(json.loads(out.stdout))
    one, two = runs["1"], runs["2"]
    print(
        json.dumps(
            {
                "steps": steps,
                "turns": turns,
                "seconds_one_thread": [r["seconds"] for r in one],
                "seconds_two_threads": [r["seconds"] for r in two],
                "best_one_over_two": min(r["seconds"] for r in one)
                / min(r["seconds"] for r in two),
                # each thread count repeats itself; across them, the sums' order may differ
                "repeatable": all(len({r["weights"] for r in rs}) == 1 for rs in (one, two)),
                "same_weights": len({r["weights"] for r in one + two}) == 1,
                "same_episodes": len({r["episodes"] for r in one + two}) == 1,
                "runs": runs,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
