"""What a Kitchen segment changed: the family's hooks for annexation's effect reading.

Annexation reads an option's effect as the change of the persistent features from a segment's
start to its end. Two Kitchen facts bear on it, and live here rather than in annexation:

* an observation zeroes the row of every object out of view, so an object that merely left the
  view would look as if it lost its attributes and its place (:func:`visible_effects`);
* over the held-object abstraction the held object is anonymous, so what happens to it shows
  on its own row only, object by object (:func:`lift_held`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from optlib.envs.kitchen.spec import N_ATTRS, N_OBJECTS, PICKED

VISIBLE_COL = 8
"""The "visible" attribute column of an object's row (docs/envs/kitchen.md)."""


def visible_effects(start: np.ndarray, end: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``start``/``end`` observations ``[n, obs_dim]`` with each object's row counted only where
    the object is in view at both ends: rows of objects hidden at either end are cleared at
    both (isPickedUp kept: the held object is always in view), so only real changes remain."""
    n, rows, cols = len(start), N_OBJECTS, N_ATTRS + N_OBJECTS
    s = np.asarray(start).reshape(n, rows, cols).copy()
    e = np.asarray(end).reshape(n, rows, cols).copy()
    hidden = (s[:, :, VISIBLE_COL] < 0.5) | (e[:, :, VISIBLE_COL] < 0.5)
    keep_cols = np.ones(cols, dtype=bool)
    keep_cols[PICKED] = False
    for a in (s, e):
        sub = a[:, :, keep_cols]
        sub[hidden] = 0
        a[:, :, keep_cols] = sub
    return s.reshape(n, -1), e.reshape(n, -1)


def lift_held(
    raw_start: np.ndarray,
    raw_end: np.ndarray,
    start: np.ndarray,
    end: np.ndarray,
    names: Sequence[str],
) -> tuple[np.ndarray, np.ndarray, list[str], dict[str, Any]]:
    """Add the raw row of the object held at each segment's start as ``held.*`` features.

    ``raw_*``: the segments' observations; ``start``/``end``: the same over the held-object
    abstraction, with their feature ``names``. The lifted row states what happened to "the
    object held at the start", whatever it is; that object's own row and containment column are
    cleared in the abstract part so that the effect is not counted twice. Returns the new
    start and end, their names, and the lift's description (what the option runtime needs to
    compute the same features)."""
    n, rows, cols = len(raw_start), N_OBJECTS, N_ATTRS + N_OBJECTS
    s_raw = np.asarray(raw_start).reshape(n, rows, cols)
    e_raw = np.asarray(raw_end).reshape(n, rows, cols)
    held = np.where(s_raw[:, :, PICKED].max(1) > 0.5, s_raw[:, :, PICKED].argmax(1), -1)
    a_s = np.asarray(start).reshape(n, rows, cols).copy()
    a_e = np.asarray(end).reshape(n, rows, cols).copy()
    lift_s = np.zeros((n, cols), np.float32)
    lift_e = np.zeros((n, cols), np.float32)
    for i, h in enumerate(held):
        if h < 0:
            continue
        lift_s[i], lift_e[i] = s_raw[i, h], e_raw[i, h]
        for a in (a_s, a_e):
            a[i, h, :] = 0
            a[i, :, N_ATTRS + h] = 0
    out_start = np.concatenate([a_s.reshape(n, -1), lift_s], axis=1)
    out_end = np.concatenate([a_e.reshape(n, -1), lift_e], axis=1)
    row_names = [x.split(".", 1)[1] for x in names[cols : 2 * cols]]  # the 2nd object's row
    out_names = [*names, *(f"held.{x}" for x in row_names)]
    lift = {"type": "held", "rows": rows, "cols": cols, "picked": PICKED}
    return out_start, out_end, out_names, lift
