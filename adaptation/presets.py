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
"""Named sets of config overrides; each env family adds its own to them through its
``agent_presets`` hook (``envs.contract.OPTIONAL``: CraftWorld's, the Kitchen's and MiniGrid's
are in their ``api`` modules).

* ``default``: the best agent measured (docs/experiments.md, Table 2 and Figure 13): ``tuned``
  plus, on CraftWorld, the symmetric base network, self-imitation, the move-back and the revisit
  masks and, from halfway through the run, the tried-actions mask, and on
  the Kitchen self-imitation, a second pass and the base network's schedules. What a command
  with no ``--preset`` trains.
* ``tuned``: ours for the base network's rows - options outside their initiation sets masked, a
  faster and less random base network, GAE lambda 0.95 (the sweep behind it is in
  docs/experiments.md, "The tuned preset"). The shipped streams name it.
* ``thesis``: the thesis's hyperparameters exactly (the dataclass's defaults), including the base
  network sharing the high level's critic (Sec. 4.1): a reproduction and an ablation row.
"""
