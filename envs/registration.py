"""gymnasium registration of optlib's environments (ids under the ``optlib/`` namespace)."""

from __future__ import annotations

import gymnasium as gym

_IDS = {
    "optlib/CraftWorld-v0": dict(
        entry_point="optlib.envs.craftworld.env:CraftWorldEnv",
        vector_entry_point="optlib.envs.craftworld.vector:CraftWorldVectorEnv",
    ),
    "optlib/Kitchen-v0": dict(
        entry_point="optlib.envs.kitchen.env:KitchenEnv",
        vector_entry_point="optlib.envs.kitchen.vector:KitchenVectorEnv",
    ),
}

for _id, _kw in _IDS.items():
    if _id not in gym.registry:
        gym.register(id=_id, **_kw)

REGISTERED_IDS = tuple(_IDS)
