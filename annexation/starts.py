"""Start states of a packaged option: where :func:`optlib.annexation.annex.annex` evaluates it
from (its step 3).

From the agent's own experience: the handovers of its recorded episodes
(:func:`experience_starts`) or, for a run that recorded no states, where a random walk of the
run's own options leads (:func:`walk_starts`). :func:`oracle_start_states` reads the planner:
tests and experiments only, never annex.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from optlib.adaptation.experience import Experience, decode_state
from optlib.adaptation.neural_option import NeuralOption, load_option
from optlib.core.errors import OptlibError
from optlib.core.seeding import annex_world_seed
from optlib.envs.options import Option


@dataclass
class StartState:
    """A sampled start state: the world snapshot and where it came from."""

    snapshot: Any
    obs: np.ndarray
    seed: int
    kind: str
    """``training`` (where the recipe needed a missing option) or ``random`` (agent moved)."""


def oracle_start_states(
    env: str,
    task: str,
    had: Sequence[str],
    *,
    worlds: int,
    seed: int,
    world_seed_base: int = 900_000,
) -> list[StartState]:
    """ORACLE: start states of ``task``'s missing subtasks on fresh worlds, from the planner.

    Never used by :func:`annex` (which starts from the agent's own recorded handovers, see
    :func:`experience_starts`); tests and experiments use it to check an option on a task's
    steps that they know from the recipe.

    Walk the recipe (the planner's shortest option sequence) with the env's pre-encoded options
    in teleport mode; each time the recipe reaches an option not in ``had`` - a subtask the run
    lacked, where its base network had to take over - record the state (a *training start*),
    and the same state with the agent moved to a random free cell (a *random start*), then let
    the pre-encoded option do that step so that the walk goes on to later missing steps.
    """
    from optlib.envs.catalog import family
    from optlib.envs.smdp import SMDPEnv

    api = family(env)
    rng = np.random.default_rng(seed)
    have = set(had)
    starts: list[StartState] = []
    cache: dict[str, Option] = {}
    for w in range(worlds):
        wseed = world_seed_base + seed * 1000 + w
        inner_env = api.make_env(task)
        smdp = SMDPEnv(inner_env, [], mode="teleport", base=True)
        smdp.reset(seed=wseed)
        u = inner_env.unwrapped
        plans = api.plan(task, u.state)
        if not plans:
            continue
        for step_name in plans[0]:
            opt = cache.get(step_name) or cache.setdefault(step_name, api.make_option(step_name))
            if step_name not in have:
                snap = u.snapshot()
                starts.append(StartState(snap, np.array(u.state.obs), wseed, "training"))
                u.relocate_agent(rng)
                starts.append(StartState(u.snapshot(), np.array(u.state.obs), wseed, "random"))
                u.restore(snap)
            if not opt.can_start(u.state):
                break
            out = u.teleport(opt)
            if out.terminated or out.truncated:
                break
    return starts


def _ready(option: NeuralOption) -> Callable[[np.ndarray], bool]:
    """Whether ``option`` can start at an observation (its learnt initiation, not yet done)."""
    from types import SimpleNamespace

    return lambda obs: bool(option.can_start(SimpleNamespace(obs=np.asarray(obs))))


def experience_starts(
    env: str,
    task: str,
    exp: Experience,
    ready: Callable[[np.ndarray], bool],
    *,
    split: str = "eval",
    cap: int = 30,
    seed: int = 0,
) -> list[StartState]:
    """Start states from the agent's recorded handovers where ``ready`` holds.

    A *training start* is a state where the run's high-level policy handed control to its base
    network in a recorded episode (restored from the recorded env state); its *random start*
    is the same state with the agent moved to a random free place. ``split``: ``eval`` takes
    the handovers of episodes ``e % 3 != 2``, ``calib`` those of ``e % 3 == 2`` (the action
    temperature is chosen on separate states). At most ``cap`` training starts, earliest
    episodes first.
    """
    from optlib.envs.catalog import family

    api = family(env)
    rng = np.random.default_rng(seed)
    want = 2 if split == "calib" else None
    out: list[StartState] = []
    inner = api.make_env(task)
    u = inner.unwrapped
    for h in range(len(exp.handover_obs)):
        if sum(s.kind == "training" for s in out) >= cap:
            break
        e = int(exp.handover_episode[h])
        if (e % 3 == 2) != (want == 2) or not ready(exp.handover_obs[h]):
            continue
        blob = exp.handover_state[h]
        if blob is None:
            continue
        wseed = int(exp.episode_seed[e])
        inner.reset(seed=wseed)
        u.load_state_dict(decode_state(blob))
        snap = u.snapshot()
        out.append(StartState(snap, np.array(u.state.obs), wseed, "training"))
        u.relocate_agent(rng)
        out.append(StartState(u.snapshot(), np.array(u.state.obs), wseed, "random"))
    inner.close()
    return out


def walk_starts(
    lib: Any,
    env: str,
    task: str,
    had: Sequence[str],
    ready: Callable[[np.ndarray], bool],
    *,
    worlds: int,
    seed: int,
    run_seed: int = 0,
    purpose: str = "eval",
    max_decisions: int = 30,
) -> list[StartState]:
    """Start states for a run that recorded no handover states: where its own options lead.

    On fresh worlds of ``task`` (annexation's own for the run's ``run_seed`` and ``purpose``,
    :func:`optlib.core.seeding.annex_world_seed`, which no run trains on), the run's options
    (``had``, loaded from the library) are played in a random order, a random one that can
    start at each decision, until ``ready``
    holds (the new option's learnt initiation): that state is a training start, and the same
    state with the agent moved is a random start. No planner, no option the run lacked.
    """
    from optlib.envs.catalog import family
    from optlib.envs.smdp import SMDPEnv

    api = family(env)
    rng = np.random.default_rng(seed)
    opts = []
    for n in had:
        try:
            opts.append(load_option(lib, n, seed=seed))
        except OptlibError:
            continue
    out: list[StartState] = []
    for w in range(worlds):
        wseed = annex_world_seed(run_seed, purpose, w)
        inner = api.make_env(task)
        smdp = SMDPEnv(inner, opts, mode="teleport", base=True)
        smdp.reset(seed=wseed)
        u = inner.unwrapped
        for _ in range(max_decisions):
            if ready(u.state.obs):
                snap = u.snapshot()
                out.append(StartState(snap, np.array(u.state.obs), wseed, "training"))
                u.relocate_agent(rng)
                out.append(StartState(u.snapshot(), np.array(u.state.obs), wseed, "random"))
                break
            can = [i for i, o in enumerate(opts) if o.can_start(u.state)]
            if not can:
                break
            _, _, te, tr, _ = smdp.step(int(can[int(rng.integers(len(can)))]))
            if te or tr:
                break
        inner.close()
    return out
