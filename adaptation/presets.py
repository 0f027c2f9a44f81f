"""Named sets of ``AgentConfig`` overrides (``--preset``, a stream's ``preset``): the agent
every command trains by default, ``tuned`` and the thesis's settings exactly.

The overrides name fields by the flat names of ``adaptation.config.FLAT_NAMES`` (the names the
docs spell them by); ``adaptation.config.preset`` returns them by their dotted names.
"""

from __future__ import annotations

from typing import Any

_TUNED: dict[str, Any] = {
    "mask_unavailable": True,
    "base_lr": 1e-3,
    "base_ent_coef": 0.03,
    "gae_lambda": 0.95,
}

DEFAULT_PRESET = "default"
"""The preset every command, stream and experiment uses when none is named."""

PRESETS: dict[str, dict[str, Any]] = {
    "default": dict(_TUNED),
    "tuned": dict(_TUNED),
    "thesis": {"base_shared_critic": True},
}
"""Named sets of config overrides; per env family, ``PRESET_ENV`` adds to them.

* ``default``: the best agent measured (docs/experiments.md, Table 2 and Figure 13): ``tuned``
  plus, on CraftWorld, the symmetric base network, self-imitation and the move-back mask, and on
  the Kitchen self-imitation, a second pass and the base network's schedules. What a command
  with no ``--preset`` trains.
* ``tuned``: ours for the base network's rows - options outside their initiation sets masked, a
  faster and less random base network, GAE lambda 0.95 (the sweep behind it is in
  docs/experiments.md, "The tuned preset"). The shipped streams name it.
* ``thesis``: the thesis's hyperparameters exactly (the dataclass's defaults), including the base
  network sharing the high level's critic (Sec. 4.1): a reproduction and an ablation row.
"""

_TUNED_CRAFTWORLD: dict[str, Any] = {
    "mask_repeated_noop": True,
    "base_ent_coef_final": 0.0,
    "base_epochs": 2,
    "base_lr_final": 3e-4,
}

PRESET_ENV: dict[tuple[str, str], dict[str, Any]] = {
    ("tuned", "craftworld"): dict(_TUNED_CRAFTWORLD),
    ("tuned", "kitchen"): {"ent_coef": 0.01},
    ("default", "craftworld"): {
        **_TUNED_CRAFTWORLD,
        "base_symmetric": True,
        "base_sil": True,
        "mask_backtrack": True,
    },
    ("default", "kitchen"): {
        "ent_coef": 0.01,
        "base_ent_coef_final": 0.0,
        "base_lr_final": 3e-4,
        "base_epochs": 2,
        "base_sil": True,
    },
}
"""Env-specific additions to a preset. CraftWorld: the base network never repeats an action
that left the observation unchanged (sound there, see ``adaptation.noop``), its entropy bonus
falls to 0 over the run, it makes two passes over each rollout (the second with PPO's clipped
surrogate) and its learning rate falls from 1e-3 to 3e-4 over the run. Kitchen: the thesis's
high-level entropy bonus of 0.5 keeps that policy near uniform, so ``tuned`` lowers it to 0.01
(CraftWorld's is already 0); ``default`` adds CraftWorld's base-network schedules, the second
pass and self-imitation (chosen on seed 100, docs/experiments.md "Kitchen: the default's base
network"), not the move masks (the Kitchen has no moves) nor the symmetric network."""
