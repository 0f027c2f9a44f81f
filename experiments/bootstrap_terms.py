"""Diagnostic: how large the shaping rule's two bootstrap approximations are (docs/adaptation.md,
"Base reward rules").

The default agent (plank [wood] + base and bridge [wood, workshop2] + base, tuning seeds 100 and
up) is trained as ``optlib train`` trains it; before each update, on the rollout just collected:

* ``rollout_end_gap``: where the base network acted at the rollout's last decision and its
  episode goes on, the high level's probability of the base at the next state masked as the
  high level chooses (``mask_unavailable``) less the unmasked one that the update bootstraps
  with (over all of training, and over its last tenth);
* ``truncated``: the share of the base network's steps whose episode was truncated there (its
  time limit), where the update bootstraps no ``V_base`` at all, and the unmasked probability
  of the base at those final states (the weight the omitted term would have).

Each bootstrap error is at most that probability (gap) times ``V_base(s')``, itself at most the
task's reward (1). Usage: python experiments/bootstrap_terms.py STEPS SEEDS. Prints JSON.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import torch

from optlib.adaptation.config import for_env
from optlib.adaptation.config import preset as preset_overrides
from optlib.adaptation.policy import masked_logits
from optlib.adaptation.trainer import Trainer

ROWS = {"plank": ["get_wood"], "bridge": ["get_wood", "use_workshop2"]}
TUNING_SEED = 100


def measure(task: str, options: list[str], steps: int, seed: int) -> dict[str, float]:
    cfg = for_env("craftworld", **preset_overrides("default", "craftworld"))
    cfg = cfg.replace(task=task, options=options, total_steps=steps, seed=seed)
    tr = Trainer(cfg)
    agent, buf = tr.agent, tr.buf
    gaps, late, ends, trunc_p = [], [], 0, []
    base_steps = trunc_steps = 0
    while tr.step < cfg.run.total_steps:
        tr.collect()
        base = buf.choices == agent.base_index
        goes_on = base[-1] & (buf.episode_ends[-1] == 0)
        with torch.no_grad():
            logits = agent.high_actor.act_forward(torch.from_numpy(buf.next_obs[-1]))
            p = torch.softmax(logits, -1)[:, agent.base_index].numpy()
            masks = tr.collector.envs.option_masks(agent.n_choices)
            pm = torch.softmax(masked_logits(logits, masks), -1)[:, agent.base_index].numpy()
            cut = base & (buf.truncated > 0) & (buf.terminated == 0)
            if cut.any():
                final = torch.from_numpy(buf.next_obs[cut])
                trunc_p += torch.softmax(agent.high_actor.act_forward(final), -1)[
                    :, agent.base_index
                ].tolist()
        gaps += (pm - p)[goes_on].tolist()
        if tr.step > 0.9 * cfg.run.total_steps:  # the last tenth: the trained agent
            late += (pm - p)[goes_on].tolist()
        ends += int(goes_on.sum())
        base_steps += int(base.sum())
        trunc_steps += int(cut.sum())
        agent.progress = tr.step / cfg.run.total_steps
        agent.update(buf)
        if tr.sil is not None:
            agent.sil_update(tr.sil)
    g = np.asarray(gaps)
    return {
        "rollout_ends_with_base": ends,
        "rollout_end_gap_mean": float(g.mean()) if g.size else 0.0,
        "rollout_end_gap_max": float(g.max()) if g.size else 0.0,
        "rollout_end_gap_last_tenth": float(np.mean(late)) if late else 0.0,
        "base_steps": base_steps,
        "truncated_share": trunc_steps / max(base_steps, 1),
        "truncated_p_base_mean": float(np.mean(trunc_p)) if trunc_p else 0.0,
    }


def main(steps: int, seeds: int) -> dict:
    rows = {}
    for task, options in ROWS.items():
        per_seed = [measure(task, options, steps, TUNING_SEED + s) for s in range(seeds)]
        rows[task] = {
            "options": options,
            "per_seed": per_seed,
            **{
                k: float(np.mean([r[k] for r in per_seed]))
                for k in per_seed[0]
                if k not in ("rollout_ends_with_base", "base_steps")
            },
        }
    return {"steps": steps, "seeds": seeds, "seed_start": TUNING_SEED, "rows": rows}


if __name__ == "__main__":
    print(json.dumps(main(int(sys.argv[1]), int(sys.argv[2])), indent=1))
