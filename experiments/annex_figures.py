"""The annexation figures of docs/annexation.md, measured on base networks trained by imitation.

    python experiments/annex_figures.py [--seeds 3] [--out runs/annex-figures.json]

For each seed: a CraftWorld plank run (get_wood + a base network that crafts at workshop0) is
annexed; the option's success from its training starts and from random starts is reported,
with and without random restarts in the base network's training data; the Kitchen bottle run
(pickup_bottle + a base network that puts the bottle down) is annexed with the held-object
abstraction and evaluated on the mug task, beside the same run annexed without it.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from optlib.adaptation.config import for_env
from optlib.adaptation.networks import numpy_state_dict
from optlib.annexation.annex import (
    AnnexSettings,
    annex,
    evaluate_option,
    prepare,
    sample_start_states,
)
from optlib.annexation.imitation import imitation_actor, record_segments
from optlib.annexation.neural_option import load_option
from optlib.annexation.stream import prepare_library
from optlib.library.store import OptionLibrary

BOTTLE = "put_crockery_bottle_on_table_countertop-v000"
MUG = "serve_beverage_coffee_on_table_countertop-v002"


def _run(lib, env: str, task: str, had: list[str], seed: int, relocate: bool = True) -> int:
    net = imitation_actor(task, had, env=env, seed=seed, relocate=relocate)
    segs = record_segments(net, task, had, env=env, seed=seed)
    cfg = for_env(env, task=task, options=had, seed=seed, total_steps=1000).to_dict()
    cfg["architecture"] = {"base_actor": net.architecture()}
    return lib.add_run(
        kind="train",
        env=env,
        task=task,
        config=cfg,
        metrics={"steps": 1000, "fixture": "imitation"},
        seed=seed,
        artifacts={"base_actor": numpy_state_dict(net), "base_segments": segs},
    )


def craftworld(seed: int, relocate: bool, tmp: Path) -> dict:
    with OptionLibrary.open(tmp / f"cw-{seed}-{int(relocate)}.db") as lib:
        prepare_library(lib, "craftworld", ["use_workshop0"])
        run = _run(lib, "craftworld", "plank", ["get_wood"], seed, relocate)
        t0 = time.perf_counter()
        rep = annex(lib, run, settings=AnnexSettings(seed=seed, min_success=0.0), fit_key=False)
        o = rep["options"][0]
        return {
            "seed": seed,
            "relocate": relocate,
            "option": o["ref"],
            "effect": o["effect"],
            "success_training_starts": o["success_training_starts"],
            "success_random_starts": o["success_random_starts"],
            "closest": o["closest"][0] if o["closest"] else None,
            "annex_seconds": time.perf_counter() - t0,
        }


def kitchen(seed: int, tmp: Path) -> dict:
    with OptionLibrary.open(tmp / f"k-{seed}.db") as lib:
        prepare_library(lib, "kitchen", ["puton_countertop"])
        run = _run(lib, "kitchen", BOTTLE, ["pickup_bottle"], seed)
        st = AnnexSettings(seed=seed, min_success=0.0)
        rep = annex(lib, run, abstraction="held-object", settings=st, fit_key=False)
        o = rep["options"][0]
        opt = load_option(lib, o["ref"], seed=seed)
        mug = sample_start_states(
            "kitchen", MUG, ["pickup_mug", "fill_mug_with_coffee"], worlds=30, seed=seed
        )
        _, plans, _ = prepare(lib, run, abstraction="none", force=True, settings=st)
        raw = plans[0].option
        return {
            "seed": seed,
            "held_object": {
                "termination": o["termination"],
                "bottle_training_starts": o["success_training_starts"],
                "bottle_random_starts": o["success_random_starts"],
                "mug": evaluate_option("kitchen", MUG, opt, mug),
            },
            "none": {
                "termination": raw.termination.text(),
                "mug": evaluate_option("kitchen", MUG, raw, mug),
            },
        }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    out: dict = {"craftworld": [], "kitchen": []}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for s in range(args.seeds):
            for relocate in (False, True):
                out["craftworld"].append(craftworld(s, relocate, tmp))
            out["kitchen"].append(kitchen(s, tmp))
    cw = out["craftworld"]
    out["summary"] = {
        f"craftworld_relocate_{r}": {
            k: float(np.mean([x[k] for x in cw if x["relocate"] == r]))
            for k in ("success_training_starts", "success_random_starts")
        }
        for r in (False, True)
    }
    out["summary"]["kitchen_mug_success_held_object"] = float(
        np.mean([k["held_object"]["mug"]["training_starts"]["success"] for k in out["kitchen"]])
    )
    out["summary"]["kitchen_mug_initiated_none"] = float(
        np.mean([k["none"]["mug"]["training_starts"]["initiated"] for k in out["kitchen"]])
    )
    text = json.dumps(out, indent=1, default=float)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
