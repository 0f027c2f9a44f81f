"""Where an episode began, as plain JSON: enough to rebuild the world it started in.

A gymnasium env draws its initial state from ``env.unwrapped.np_random`` at ``reset``. Reading
that generator's state just before a reset (or the seed the reset was given) names the episode's
world exactly, in a few dozen bytes, for any env whose reset draws from nothing else. The
training loop only *records* these; experiments replay them afterwards to compute oracle
columns on the very worlds the agent played (``adaptation.experiments``: the shortest
primitive path of each solved episode). Nothing an agent does reads them.
"""

from __future__ import annotations

from typing import Any

from optlib.core.errors import InvalidInputError


def episode_start(env: Any, seed: int | None = None) -> dict[str, Any]:
    """The start of the episode that ``env.reset(seed=seed)`` is about to begin: ``{"seed": s}``
    for a seeded reset, else ``{"rng": ...}``, the generator's state before the reset."""
    if seed is not None:
        return {"seed": int(seed)}
    return rng_start(env.unwrapped.np_random)


def rng_start(rng: Any) -> dict[str, Any]:
    """The start of the episode that a reset drawing from generator ``rng`` is about to begin
    (:func:`episode_start` of an unseeded reset; a batched env keeps a generator per world)."""
    return {"rng": rng.bit_generator.state}  # a fresh dict per read


def reset_to_start(env: Any, start: dict[str, Any]) -> tuple[Any, dict[str, Any]]:
    """Reset ``env`` into the world that :func:`episode_start` named; ``reset``'s result."""
    if "seed" in start:
        return env.reset(seed=int(start["seed"]))
    if "rng" not in start:
        raise InvalidInputError(f"an episode start names a seed or an rng state, not {start!r}")
    env.reset(seed=0)  # makes the generator, whose state is then replaced
    bits = env.unwrapped.np_random.bit_generator
    if bits.state.get("bit_generator") != start["rng"].get("bit_generator"):
        raise InvalidInputError(
            f"the episode started on a {start['rng'].get('bit_generator')} generator, "
            f"this env has {bits.state.get('bit_generator')}"
        )
    bits.state = start["rng"]
    return env.reset()
