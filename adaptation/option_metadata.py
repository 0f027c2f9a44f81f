"""What a neural option's ``metadata`` may hold (what annex writes and a load reads), checked
where a record comes in: at load (:func:`optlib.adaptation.neural_option.load_option`), and by
``optlib import`` and ``optlib check`` before anything trains on it. A forged or damaged record
is then one line naming the field, never a ``ValueError`` from deep inside a run."""

from __future__ import annotations

import math
import numbers
from typing import Any

from optlib.core.errors import IntegrityError
from optlib.core.limits import MAX_STEPS


def _int(value: Any, lo: int, hi: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and lo <= value <= hi


def check_metadata(name: str, meta: Any, n_actions: int | None = None) -> None:
    """Refuse ``meta`` of neural option ``name`` unless every field a load reads has its type
    and range (``n_actions``, where known: the move tables' length); IntegrityError otherwise."""

    def bad(field: str, want: str) -> IntegrityError:
        got = repr(meta.get(field))[:40]
        return IntegrityError(f"option {name!r}: metadata {field} must be {want}, got {got}")

    if meta is None:
        return
    if not isinstance(meta, dict):
        raise IntegrityError(
            f"option {name!r}: metadata must be a table, got {type(meta).__name__}"
        )
    if "max_steps" in meta and not _int(meta["max_steps"], 1, MAX_STEPS):
        raise bad("max_steps", f"an integer in [1, {MAX_STEPS}]")
    if "revisit" in meta and not _int(meta["revisit"], 0, MAX_STEPS):
        raise bad("revisit", "an integer >= 0")
    t = meta.get("temperature", 1.0)
    if isinstance(t, bool) or not isinstance(t, numbers.Real) or not (math.isfinite(t) and t > 0):
        raise bad("temperature", "a finite number > 0")
    for flag in ("greedy", "mask_repeated_noop", "mask_tried"):
        if not isinstance(meta.get(flag, False), bool):
            raise bad(flag, "true or false")
    n = n_actions if n_actions is not None else 10**6
    back = meta.get("back_moves")
    if back is not None and not (
        isinstance(back, list)
        and (n_actions is None or len(back) == n_actions)
        and all(_int(b, -1, n - 1) for b in back)
    ):
        raise bad("back_moves", "a list of an action (or -1) per action")
    offsets = meta.get("move_offsets")
    if offsets is not None and not (
        isinstance(offsets, list)
        and (n_actions is None or len(offsets) == n_actions)
        and all(
            isinstance(r, list) and len(r) == 2 and all(_int(v, -(2**31), 2**31) for v in r)
            for r in offsets
        )
    ):
        raise bad("move_offsets", "a list of [dy, dx] integer pairs, one per action")
    lift = meta.get("lift")
    if lift and not (
        isinstance(lift, dict)
        and all(_int(lift.get(k), 1, 10**6) for k in ("rows", "cols"))
        and _int(lift.get("picked"), 0, int(lift["cols"]) - 1)
    ):
        raise bad("lift", "a table of integer rows, cols and picked (a column)")
    arch = meta.get("architecture")
    if arch is not None and not (
        isinstance(arch, dict) and isinstance(arch.get("symmetries") or "", str)
    ):
        raise bad("architecture", "a table whose symmetries names an env family")


def check_record_metadata(option: dict[str, Any], who: str | None = None) -> None:
    """:func:`check_metadata` of a library record or an export's option record (a neural one;
    other kinds carry no metadata a load reads), its action count from its action space."""
    if option.get("kind") != "neural":
        return
    n = (option.get("action_space") or {}).get("n")
    n = n if isinstance(n, int) and not isinstance(n, bool) else None
    check_metadata(who or str(option.get("name")), option.get("metadata"), n)
