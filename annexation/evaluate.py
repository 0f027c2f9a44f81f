"""A packaged option run from start states: its success (:func:`evaluate_option`), its action
temperature (:func:`_calibrate_temperature`) and how often each library option does what it
does (:func:`behaviour_matches`, the duplicate check): steps 4 and 5 of
:func:`optlib.annexation.annex.annex`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from optlib.adaptation.neural_option import NeuralOption, load_option
from optlib.annexation.hooks import _gate_visible
from optlib.annexation.segments import Segments, effect_mask
from optlib.annexation.starts import StartState
from optlib.core.errors import OptlibError
from optlib.envs.options import Option


def _run_option(
    env: str, task: str, start: StartState, option: Option
) -> tuple[bool, np.ndarray | None, bool]:
    """Run ``option`` from ``start``: (started, end observation or None, stopped by itself)."""
    from optlib.envs.catalog import family
    from optlib.envs.smdp import SMDPEnv

    api = family(env)
    inner_env = api.make_env(task)
    smdp = SMDPEnv(inner_env, [option], mode="teleport", base=True)
    smdp.reset(seed=start.seed)
    u = inner_env.unwrapped
    u.restore(start.snapshot)
    if not option.can_start(u.state):
        return False, None, False
    if getattr(option, "teleportable", True):
        u.teleport(option)
    else:
        smdp.run_primitive(option)
    return True, np.array(u.state.obs), bool(option.should_stop(u.state))


def _calibrate_temperature(
    env: str, task: str, option: NeuralOption, starts: Sequence[StartState], temps: Sequence[float]
) -> tuple[float, dict[str, float]]:
    """The temperature (of ``temps``) with the best success from ``starts``; ties: the first."""
    scores: dict[str, float] = {}
    best, best_t = -1.0, float(temps[0])
    for t in temps:
        option.temperature = float(t)
        option.seed(0)
        ok = n = 0
        for s in starts:
            ran, _end, reached = _run_option(env, task, s, option)
            n += int(ran)
            ok += int(ran and reached)
        score = ok / n if n else 0.0
        scores[str(t)] = score
        if score > best:
            best, best_t = score, float(t)
    return best_t, scores


def evaluate_option(
    env: str, task: str, option: NeuralOption, starts: Sequence[StartState]
) -> dict[str, Any]:
    """Success of ``option`` from the training starts and from the random starts.

    Success = its termination condition holds when it stops (it reached its effect within its
    duration cap). ``initiated`` is the share of start states where it could start.
    """
    out: dict[str, Any] = {}
    for kind in ("training", "random"):
        group = [s for s in starts if s.kind == kind]
        started = ok = 0
        for s in group:
            ran, _end, reached = _run_option(env, task, s, option)
            if not ran:
                continue
            started += 1
            ok += int(reached)
        out[f"{kind}_starts"] = {
            "n": len(group),
            "initiated": started / len(group) if group else math.nan,
            "success": ok / started if started else math.nan,
            "n_started": started,
        }
    return out


# -- duplicates -------------------------------------------------------------------------------


def _outcome(
    env: str, start_obs: np.ndarray, end: np.ndarray | None, mask: np.ndarray
) -> tuple | None:
    """The persistent-feature change from ``start_obs`` to ``end`` as a hashable tuple."""
    if end is None:
        return None
    # what merely left the view did not change (the family's hook; Kitchen's objects)
    g = _gate_visible(env, Segments(np.asarray(start_obs)[None], np.asarray(end)[None], [0]))
    start_obs, end = g.start_obs[0], g.end_obs[0]
    d = (np.asarray(end) > 0.5).astype(np.int8) - (np.asarray(start_obs) > 0.5).astype(np.int8)
    d = d * mask
    return tuple(int(i) * int(d[i]) for i in np.flatnonzero(d))


def behaviour_matches(
    lib: Any,
    env: str,
    task: str,
    option: NeuralOption,
    starts: Sequence[StartState],
    *,
    exclude: Sequence[str] = (),
) -> list[dict[str, Any]]:
    """How often each library option of ``env`` does what ``option`` does, on ``starts``.

    ``option`` is run from every start state; where it changed the persistent features (its
    successes: what it achieves), each library option is run from the same state, and agrees
    when it makes exactly the same change. A library option that agrees almost everywhere
    already does this subtask: the new one would be redundant. A learned library option (it
    samples its actions) agrees when one of three tries makes the change. Returns one row per library
    option, most similar first: ``{ref, name, agreement, n}`` (n = states the option changed).
    """
    mask = effect_mask(env, len(starts[0].obs)) if starts else None
    mine = []
    for s in starts:
        ran, end, _ = _run_option(env, task, s, option)
        mine.append(_outcome(env, s.obs, end, mask) if ran else None)
    rows = []
    for rec in lib.find(env=env):
        if rec.ref in exclude or rec.name in exclude:
            continue
        try:
            other = load_option(lib, rec.ref, seed=0)
        except OptlibError:
            continue
        agree = n = 0
        for s, m in zip(starts, mine, strict=True):
            if not m:  # not started, or changed nothing
                continue
            n += 1
            # A learned (stochastic) option gets three tries: can it make this change here?
            for _ in range(1 if getattr(other, "teleportable", True) else 3):
                ran, end, _ = _run_option(env, task, s, other)
                if ran and _outcome(env, s.obs, end, mask) == m:
                    agree += 1
                    break
        rows.append(
            {"ref": rec.ref, "name": rec.name, "agreement": agree / n if n else 0.0, "n": n}
        )
    rows.sort(key=lambda r: -r["agreement"])
    return rows


def same_run_twin(
    lib: Any,
    env: str,
    run_id: int,
    effect: Sequence[Sequence[int]],
    abstraction: str,
    *,
    exclude: Sequence[str] = (),
) -> dict[str, Any] | None:
    """A library option annexed from the same run with the same effect and abstraction: the
    same skill annexed again. Found by provenance, since the behaviour check samples: an
    unreliable option (one that succeeds from about half its starts) repeats itself within
    three tries on too few states to reach the 90 % threshold, so annexing one run twice
    would add it twice. Returned as a match row of agreement 1 (``same_run``), else None."""
    want = [list(map(int, e)) for e in effect]
    for rec in lib.find(env=env):
        if rec.ref in exclude or rec.name in exclude or rec.kind != "neural":
            continue
        if rec.abstraction != abstraction or rec.metadata.get("effect") != want:
            continue
        if lib.lineage(rec.ref)["lineage"].get("run_id") == run_id:
            return {"ref": rec.ref, "name": rec.name, "agreement": 1.0, "n": 0, "same_run": True}
    return None


def duplicate_text(dup: dict[str, Any], run_id: int) -> str:
    """Why a match row (:func:`same_run_twin`, :func:`behaviour_matches`) is a duplicate."""
    if dup.get("same_run"):
        return f"is {dup['ref']} again: annexed from run {run_id} with the same effect"
    return (
        f"behaves like {dup['ref']} on {dup['agreement']:.0%} of {dup['n']} start states: "
        "a near-duplicate"
    )
