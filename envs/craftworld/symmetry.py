"""The grid's 8 symmetries (reflections and rotations) as permutations of what an agent sees.

CraftWorld's rules do not care which way is up: mirror or rotate a world around its agent and
every step plays out mirrored. The observation is agent-centred (a 5 x 5 local window and a 5 x 5
grid of pooled blocks, both centred on the agent), so each symmetry ``g`` of the square acts on it
as a permutation of the 2091 values, and on the actions as a permutation of the four moves (USE
stays). ``x_g = x[obs_perms[g]]`` is what the agent would see in the transformed world, and its
action ``a`` there is ``act_perms[g][a]``. ``adaptation.networks.SymmetricMLP`` uses them to make
a network equivariant (``AgentConfig.base_symmetric``).
"""

from __future__ import annotations

import numpy as np

from optlib.envs.craftworld.obs import BLOCK, LOCAL
from optlib.envs.craftworld.world import DX, DY

MOVES = tuple(zip(DY, DX, strict=True))
"""(dy, dx) of actions 0-3: DOWN, UP, LEFT, RIGHT (4 is USE), the world's own."""


def _transform(g: int, dy: int, dx: int) -> tuple[int, int]:
    """Symmetry ``g`` (bits: transpose, then flip rows, then flip columns) of an offset."""
    if g & 4:
        dy, dx = dx, dy
    if g & 2:
        dy = -dy
    if g & 1:
        dx = -dx
    return dy, dx


def symmetries(n_kinds: int) -> tuple[np.ndarray, np.ndarray]:
    """``(obs_perms [8, obs_dim], act_perms [8, 5])``; row 0 is the identity."""
    assert LOCAL == BLOCK  # both grids are 5 x 5 around the agent, so one map serves both
    half = LOCAL // 2
    n_cells = LOCAL * LOCAL
    obs_dim = 2 * n_cells * n_kinds + n_kinds
    obs_perms = np.tile(np.arange(obs_dim), (8, 1))
    act_perms = np.tile(np.arange(len(MOVES) + 1), (8, 1))
    kinds = np.arange(n_kinds)
    for g in range(8):
        for grid in (0, n_cells * n_kinds):  # the local window, then the pooled blocks
            for r in range(LOCAL):
                for c in range(LOCAL):
                    dy, dx = _transform(g, r - half, c - half)
                    q = (dy + half) * LOCAL + (dx + half)
                    obs_perms[g, grid + q * n_kinds + kinds] = (
                        grid + (r * LOCAL + c) * n_kinds + kinds
                    )
        for a, move in enumerate(MOVES):
            act_perms[g, a] = MOVES.index(_transform(g, *move))
    return obs_perms, act_perms
