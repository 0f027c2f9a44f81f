"""The env family's optional annexation hooks (envs/contract.py): :func:`_hook` finds one,
:func:`_gate_visible` applies ``visible_effects`` (what merely left the view did not change),
:func:`_lift_held` applies ``lift_held`` (the held object's own row, held-object abstraction)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from optlib.annexation.errors import AnnexError
from optlib.annexation.segments import Segments


def _hook(env: str, name: str) -> Callable[..., Any] | None:
    """The env family's optional annexation hook ``name`` (envs/contract.py), or None."""
    from optlib.envs.catalog import family

    return getattr(family(env), name, None)


def _gate_visible(env: str, segments: Segments) -> Segments:
    """The segments with what the family's ``visible_effects`` hook says merely left the view
    cleared (Kitchen: objects out of view); as they are where the family has no such hook."""
    hook = _hook(env, "visible_effects")
    if hook is None:
        return segments
    start, end = hook(segments.start_obs, segments.end_obs)
    return Segments(start, end, segments.lengths, dict(segments.extra))


def _lift_held(
    env: str, raw: Segments, abstract: Segments, names: list[str]
) -> tuple[Segments, list[str], dict[str, Any]]:
    """The held object's own row added as ``held.*`` features (the family's ``lift_held``)."""
    hook = _hook(env, "lift_held")
    if hook is None:
        raise AnnexError(f"the {env} env family has no lift_held hook (held-object abstraction)")
    start, end, out_names, lift = hook(
        raw.start_obs, raw.end_obs, abstract.start_obs, abstract.end_obs, names
    )
    return Segments(start, end, raw.lengths, dict(raw.extra)), out_names, lift
