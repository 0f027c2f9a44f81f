"""Environments (CraftWorld, Kitchen), their option layer and the SMDP wrapper.

Importing this package registers ``optlib/CraftWorld-v0`` and ``optlib/Kitchen-v0`` with gymnasium.
"""

from optlib.envs import registration as _registration  # noqa: F401  (registers the envs)
