"""Speed of this checkout against another one, in one command on one machine: the baseline that a
speed-up is stated against (machines differ, and a shared one's speed swings by the hour).

OLD_PYTHON is the interpreter of the other checkout's environment (``git clone`` it at the old
commit, ``make setup`` there: ``/tmp/old/.venv/bin/python``). Both interpreters run, in turn,
twice each, the same measurements in a fresh process, one torch thread:

* STEPS training steps of one run of each kind of Table 2 row with the default agent:
  options only (bridge [wood, iron, workshop2]), no base (plank, four options), base (plank
  [wood] + base), seconds, and a digest of the episodes (the same digest: the same run);
* Table 2's steps-column search (``paired_shortest.shortest_of_starts``, each world's reset
  included) on WORLDS worlds of plank and of bridge (seeds 5,000..), and a digest of the paths.

Each figure is the best of the two turns; ``old_over_new`` > 1 means this checkout is faster.

Usage: python experiments/speed_against.py OLD_PYTHON STEPS WORLDS
Prints JSON (docs/adaptation.md, "Speed of the hierarchical agent").
"""

from __future__ import annotations

import json
import subprocess
import sys

MEASURE = r"""
import hashlib, json, sys, time
import optlib
import torch
torch.set_num_threads(1)
from optlib.adaptation.config import DEFAULT_PRESET, for_env, preset
from optlib.adaptation.paired_shortest import shortest_of_starts
from optlib.adaptation.trainer import Trainer

steps, worlds = int(sys.argv[1]), int(sys.argv[2])
digest = lambda x: hashlib.sha256(json.dumps(x).encode()).hexdigest()[:12]
runs = {
    "options_only": ("bridge", ["get_wood", "get_iron", "use_workshop2"], False),
    "no_base": ("plank", ["get_wood", "get_iron", "get_rock", "get_grass"], False),
    "base": ("plank", ["get_wood"], True),
}
out = {}
for name, (task, options, base) in runs.items():
    cfg = for_env("craftworld", task=task, options=options, base=base, total_steps=steps,
                  eval_episodes=0, log_every=steps, checkpoint_every=0,
                  **preset(DEFAULT_PRESET, "craftworld"))
    trainer = Trainer(cfg)
    t0 = time.perf_counter()
    trainer.run()
    episodes = [[float(v) for v in e] for e in trainer.episodes]
    out[name] = {"seconds": time.perf_counter() - t0, "digest": digest(episodes)}
for task in ("plank", "bridge"):
    starts = [{"seed": 5000 + i} for i in range(worlds)]
    t0 = time.perf_counter()
    paths = shortest_of_starts("craftworld", task, starts)
    out[f"search_{task}"] = {"seconds": time.perf_counter() - t0, "digest": digest(paths)}
print(json.dumps(out))
"""


def _measure(python: str, steps: int, worlds: int) -> dict:
    proc = subprocess.run(
        [python, "-c", MEASURE, str(steps), str(worlds)], capture_output=True, text=True
    )
    if proc.returncode != 0:
        raise SystemExit(f"{python} failed: {proc.stderr.strip().splitlines()[-1]}")
    return json.loads(proc.stdout)


def main(old_python: str, steps: int, worlds: int) -> dict:
    turns: dict[str, list[dict]] = {"old": [], "new": []}
    for _ in range(2):
        turns["old"].append(_measure(old_python, steps, worlds))
        turns["new"].append(_measure(sys.executable, steps, worlds))
    out: dict = {"steps": steps, "worlds": worlds, "old_python": old_python, "figures": {}}
    for key in turns["new"][0]:
        old = min(t[key]["seconds"] for t in turns["old"])
        new = min(t[key]["seconds"] for t in turns["new"])
        digests = {t[key]["digest"] for side in turns.values() for t in side}
        out["figures"][key] = {
            "old_seconds": old,
            "new_seconds": new,
            "old_over_new": old / new,
            "same_result": len(digests) == 1,
        }
    return out


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3])), indent=1))
