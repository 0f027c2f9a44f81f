"""Speed: training on the batched SMDP layer against single envs, the same run both ways.

For each agent (``default``: [get_wood] + base with the default preset, ``optlib bench
train``'s hierarchical agent; ``options``: the thesis preset's [get_wood, use_workshop0] +
base on plank, whose decisions are mostly whole options) and each number of envs in SIZES,
trains STEPS steps on single envs and on the batched layer (``Trainer(smdp_batched=...)``), in
turns, REPEATS times, and reports each side's best env-steps/s, their ratio, and whether the two
runs ended the same (episodes, observations and every weight, bit for bit).

Usage: python experiments/smdp_batched.py STEPS REPEATS SIZE [SIZE ...]
Prints JSON.
"""

from __future__ import annotations

import hashlib
import json
import sys
import time

from optlib.adaptation.bench_agents import EXTENSIONS, HIERARCHICAL_OPTIONS, make_trainer

AGENTS = {
    "default": (HIERARCHICAL_OPTIONS, EXTENSIONS),
    "options": (["get_wood", "use_workshop0"], {}),
}


def one_run(agent: str, steps: int, num_envs: int, batched: bool) -> tuple[float, str]:
    options, extra = AGENTS[agent]
    trainer = make_trainer(
        "plank",
        steps,
        options,
        "shaping",
        extra=dict(extra, num_envs=num_envs),
        smdp_batched=batched,
    )
    assert (trainer.smdp is not None) == batched
    start = time.perf_counter()
    trainer.run()
    seconds = time.perf_counter() - start
    digest = hashlib.sha256(repr(trainer.episodes).encode())
    digest.update(trainer.obs.tobytes())
    for net in trainer.agent.state_dict().values():
        if isinstance(net, dict):
            for value in net.values():
                digest.update(
                    value.numpy().tobytes() if hasattr(value, "numpy") else repr(value).encode()
                )
    return trainer.step / seconds, digest.hexdigest()[:16]


def main(steps: int, repeats: int, sizes: list[int]) -> dict:
    rows = []
    for agent in AGENTS:
        for n in sizes:
            speeds: dict[bool, list[float]] = {False: [], True: []}
            digests: dict[bool, set[str]] = {False: set(), True: set()}
            for _ in range(repeats):
                for batched in (False, True):
                    rate, digest = one_run(agent, steps, n, batched)
                    speeds[batched].append(rate)
                    digests[batched].add(digest)
            single, batched = max(speeds[False]), max(speeds[True])
            rows.append(
                {
                    "agent": agent,
                    "num_envs": n,
                    "single_steps_per_s": round(single),
                    "batched_steps_per_s": round(batched),
                    "batched_over_single": round(batched / single, 3),
                    "same_result": digests[False] == digests[True] and len(digests[True]) == 1,
                }
            )
    return {"steps": steps, "repeats": repeats, "rows": rows}


if __name__ == "__main__":
    if len(sys.argv) < 4:
        raise SystemExit(__doc__.split("Usage: ")[1].splitlines()[0])
    print(json.dumps(main(int(sys.argv[1]), int(sys.argv[2]), [int(a) for a in sys.argv[3:]])))
