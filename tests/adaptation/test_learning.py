"""One short learning run per env: the trained agent beats the random policy it starts as."""

from __future__ import annotations

import numpy as np

from optlib.adaptation.config import for_env
from optlib.adaptation.trainer import Trainer


def window_means(t: Trainer, width: int, col: int) -> list[float]:
    ep = np.array([(e[0], e[col]) for e in t.episodes], dtype=np.float64)
    out = []
    for lo in range(0, t.step, width):
        sel = ep[(ep[:, 0] > lo) & (ep[:, 0] <= lo + width), 1]
        out.append(float(sel.mean()) if len(sel) else float("nan"))
    return out


def test_craftworld_learns_to_avoid_the_penalised_options():
    # get_iron / get_rock pick up what plank never needs (-0.3 each): the random start pays for
    # them; the trained high level learns get_wood -> use_workshop0.
    cfg = for_env(
        "craftworld",
        task="plank",
        options=["get_wood", "get_iron", "get_rock", "use_workshop0"],
        base=False,
        total_steps=4000,
        eval_episodes=0,
        seed=0,
    )
    t = Trainer(cfg)
    t.run()
    rewards = window_means(t, 1000, 1)
    assert rewards[0] < 0.5, rewards  # +1 at the goal, -0.3 per stray pick-up
    assert rewards[-1] > rewards[0] + 0.4, rewards


def test_kitchen_learns_a_shorter_recipe_order():
    # serve_microwaved_egg over its five options: a random order needs ~47 decisions per
    # episode; the trained high level needs far fewer (every step costs -0.002 and gamma).
    cfg = for_env(
        "kitchen",
        task="serve_microwaved_egg_on_table_countertop-v000",
        options=[
            "break_egg",
            "pickup_eggcracked",
            "puton_microwave",
            "cookon_microwave",
            "puton_countertop",
        ],
        base=False,
        total_steps=30_000,
        ent_coef=0.01,
        eval_episodes=0,
        seed=0,
    )
    t = Trainer(cfg)
    t.run()
    lengths = window_means(t, 10_000, 3)
    assert lengths[-1] < 0.85 * lengths[0], lengths
