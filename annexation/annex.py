"""Annexation: package a run's base network as new neural option(s) of the library.

``annex(lib, run_id)`` does, in order (everything before step 6 only reads):

1. loads the run's config, its base actor and its recorded base segments;
2. applies the chosen observation abstraction and learns, from the segments, one subtask per
   effect (:func:`optlib.annexation.segments.learn_subtasks`): initiation, termination and a
   duration cap - splitting when one base network covered two subtasks, refusing when the
   segments show no consistent one;
3. takes start states from the agent's own experience (:mod:`optlib.annexation.experience`):
   *training starts* are the states where the run's high-level policy handed control to its
   base network in its recorded episodes and the new option's learnt initiation holds,
   *random starts* the same states with the agent moved to a random free place (a run that
   recorded no states: where a random walk of the run's own options makes the initiation
   hold). No planner, no recipe, no option the run lacked;
4. evaluates each packaged option from both (success = its termination reached within its cap);
   the action temperature is chosen on the handovers of other episodes;
5. compares its behaviour on those start states with every option of the env in the library
   (same persistent-feature change = same behaviour) and refuses a near-duplicate unless
   ``force`` (then the new option becomes a new version of the matching name);
6. in ONE transaction: adds the option version(s) with weights, conditions, evaluation and
   lineage, fits each one's key into the env's retrieval index - labelled by OI-HRL's rule,
   whether the option appears in the agent's successful recorded episodes of the runs so far
   (:func:`experience_labels`) - and records an ``annex`` run.
   A process killed anywhere in it leaves the library as it was.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from optlib.adaptation.neural_option import (
    ACTOR_PREFIX,
    Abstraction,
    NeuralOption,
    _as_dict,
    load_option,
)
from optlib.annexation.experience import Experience, decode_state, load_experience
from optlib.annexation.segments import (
    Segments,
    Subtask,
    effect_mask,
    feature_names,
    learn_subtasks,
)
from optlib.core.errors import InvalidInputError, NotFoundError, OptlibError
from optlib.core.progress import progress
from optlib.envs.abstraction import abstraction_names
from optlib.envs.options import Option

# The names come from the env layer's registry, so a newly registered abstraction is annexable.
ABSTRACTIONS = tuple(abstraction_names())


class AnnexError(OptlibError):
    """The run cannot be annexed (no base network, duplicate, too unreliable...)."""


class DuplicateOptionError(AnnexError):
    """The packaged option behaves like one the library already has (use ``force``)."""


@dataclass
class StartState:
    """A sampled start state: the world snapshot and where it came from."""

    snapshot: Any
    obs: np.ndarray
    seed: int
    kind: str
    """``training`` (where the recipe needed a missing option) or ``random`` (agent moved)."""


@dataclass
class AnnexSettings:
    """Knobs of :func:`annex` (defaults are what ``optlib annex`` uses)."""

    eval_worlds: int = 30
    """Fresh worlds of the run's task from which start states are sampled."""
    min_success: float = 0.5
    """Refuse an option whose success from its training starts is below this."""
    duplicate_threshold: float = 0.9
    """Behaviour agreement (share of the new option's successes that a library option repeats
    from the same start states) at which it counts as a duplicate."""
    greedy: bool = False
    """Package the policy greedy (argmax) instead of sampling its actions."""
    min_support: int = 5
    """Segments a subtask needs (see :func:`learn_subtasks`)."""
    seed: int = 0
    """Seeds world sampling, relocation and the options' action sampling."""
    world_seed_base: int = 900_000
    """Worlds used here are seeded from this base (far from the training and eval seeds)."""
    temperatures: tuple[float, ...] = (1.0, 0.5, 0.25)
    """Action temperatures tried on separate calibration worlds; the option keeps the one with
    the best success from training starts (sharper sampling, fewer stray moves). Empty: 1.0."""
    key_top_p: float | None = None
    """The top-p at which the key fit's retrieval figures (``new_recall``...) are measured;
    default the index's calibrated p (a stream passes the p its tasks retrieve with)."""


@dataclass
class AnnexPlan:
    """Everything :func:`prepare` worked out for one option before anything is written."""

    name: str
    subtask: Subtask
    option: NeuralOption
    evaluation: dict[str, Any]
    duplicate: dict[str, Any] | None
    description: str
    new_version_of: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)


# -- reading the run --------------------------------------------------------------------------


def _run_parts(lib: Any, run_id: int) -> tuple[Any, dict, dict[str, np.ndarray], Segments]:
    run = lib.get_run(run_id)
    config = dict(run.config)
    if not config.get("base", False):
        raise AnnexError(f"run {run_id} trained no base network (base=False): nothing to annex")
    names = set(run.artifacts)
    for need in ("base_actor", "base_segments"):
        if need not in names:
            raise AnnexError(f"run {run_id} has no {need!r} artifact (was it evaluated?)")
    actor = lib.run_artifact(run_id, "base_actor")
    segments = Segments.from_arrays(lib.run_artifact(run_id, "base_segments"))
    return run, config, actor, segments


# -- start states -----------------------------------------------------------------------------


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
    world_seed_base: int = 900_000,
    max_decisions: int = 30,
) -> list[StartState]:
    """Start states for a run that recorded no handover states: where its own options lead.

    On fresh worlds of ``task``, the run's options (``had``, loaded from the library) are
    played in a random order, a random one that can start at each decision, until ``ready``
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
        wseed = world_seed_base + seed * 1000 + w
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


def experience_labels(
    lib: Any,
    env: str,
    option: NeuralOption,
    run_id: int,
    *,
    runs: Sequence[int] | None = None,
) -> tuple[list[tuple[str, int, bool]], dict[str, Any]]:
    """OI-HRL's key labels from the agent's own successful episodes, over ``runs``.

    ``runs``: the runs whose recorded experience is read (a stream: the tasks it has run so
    far; default: every run of ``env`` in the library with a recorded experience, and
    ``run_id``). Each successful recorded episode is one task instance ``(task, env seed)``:
    a **positive** when the option appears in it - chosen by name by the high-level policy, or
    the base network doing its subtask (a handover where its initiation held and whose end
    meets its termination) - else a **negative**. Failed episodes say nothing and are left
    out. Returns the labels and a summary (instances, positives, the tasks by their share).
    """
    from types import SimpleNamespace

    if runs is None:
        runs = [
            r.id for r in lib.runs(env=env) if "experience" in set(r.artifacts) or r.id == run_id
        ]
    ids = list(dict.fromkeys([*(int(r) for r in runs), int(run_id)]))
    rows: list[tuple[str, int, bool]] = []
    per_task: dict[str, list[int]] = {}
    for rid in ids:
        rec = lib.get_run(rid)
        exp = load_experience(lib, rid)
        if exp is None or rec.env != env or rec.task is None:
            continue
        names = [*dict(rec.config).get("options", []), "base"]
        chosen = np.zeros(exp.n_episodes, dtype=bool)
        for k, nm in enumerate(names[:-1]):
            if nm == option.name and k < exp.episode_choices.shape[1]:
                chosen |= exp.episode_choices[:, k] > 0
        did = np.zeros(exp.n_episodes, dtype=bool)
        for h in range(len(exp.handover_obs)):
            e = int(exp.handover_episode[h])
            if did[e] or not exp.episode_success[e]:
                continue
            if option.can_start(SimpleNamespace(obs=exp.handover_obs[h])) and option.should_stop(
                SimpleNamespace(obs=exp.handover_end_obs[h])
            ):
                did[e] = True
        for e in np.flatnonzero(exp.episode_success):
            used = bool(chosen[e] or did[e])
            rows.append((str(rec.task), int(exp.episode_seed[e]), used))
            per_task.setdefault(str(rec.task), []).append(int(used))
    info = {
        "rule": "appears in the agent's successful recorded episodes",
        "runs": ids,
        "instances": len(rows),
        "positives": int(sum(u for _, _, u in rows)),
        "tasks": {t: round(float(np.mean(v)), 3) for t, v in sorted(per_task.items())},
    }
    return rows, info


def learner_text(run: Any) -> str:
    """How the run's base network was learnt, for the lineage (an RL run or a named tool)."""
    cfg = dict(run.config)
    im = cfg.get("imitation")
    if run.kind == "imitation" and isinstance(im, dict):
        what = ", ".join(im.get("of", [])) or "?"
        return (
            f"imitation of {what} (DAgger: {im.get('worlds')} worlds, {im.get('rounds')} rounds, "
            f"{im.get('labels')} labelled states)"
        )
    steps = int(run.metrics.get("steps", cfg.get("total_steps", 0)) or 0)
    return f"rl ({run.kind} run, {steps} steps)"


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


# -- the pipeline -----------------------------------------------------------------------------


def prepare(
    lib: Any,
    run_id: int,
    *,
    name: str | None = None,
    abstraction: str = "none",
    force: bool = False,
    settings: AnnexSettings | None = None,
    usage: bool = True,
    hidden: Sequence[str] = (),
    label_runs: Sequence[int] | None = None,
) -> tuple[Any, list[AnnexPlan], dict[str, Any]]:
    """Steps 1-5 of :func:`annex` (read-only): the options to add, or an :class:`AnnexError`.

    ``usage``: also label task instances for the key from the agent's successful episodes
    (:func:`experience_labels`, over ``label_runs``: default every run of the env in the
    library that recorded its experience).
    ``hidden``: library options to treat as absent in the duplicate check (a stream's removed
    options: the library it simulates does not have them)."""
    st = settings or AnnexSettings()
    if abstraction not in ABSTRACTIONS:
        raise InvalidInputError(
            f"unknown abstraction {abstraction!r} (one of {', '.join(ABSTRACTIONS)})"
        )
    run, config, actor, segments = _run_parts(lib, run_id)
    env, task = run.env, run.task
    abs_ = Abstraction(abstraction)
    arch = config.get("architecture", {}).get("base_actor", {})
    in_dim = int(arch.get("layers", [segments.obs_dim])[0])
    if segments.obs_dim != in_dim:
        raise AnnexError(
            f"run {run_id}: segments hold {segments.obs_dim} observation values, its base "
            f"network reads {in_dim}"
        )
    raw_names = feature_names(env, segments.obs_dim)
    segments_fx = _gate_visible(env, segments)
    segs = segments_fx.map_obs(abs_) if abstraction != "none" else segments_fx
    names = abs_.feature_names(raw_names)
    lift = None
    if abstraction == "held-object":
        segs, names, lift = _lift_held(env, segments_fx, segs, names)
    mask = effect_mask(env, segs.obs_dim, names)
    split = learn_subtasks(segs, mask=mask, names=names, min_support=st.min_support, seed=st.seed)
    if name is not None and len(split.subtasks) > 1:
        # One name for several subtasks: number them (NAME_1, NAME_2 ...).
        names_out = [f"{name}_{i + 1}" for i in range(len(split.subtasks))]
    elif name is not None:
        names_out = [name]
    else:
        names_out = [s.slug() for s in split.subtasks]
    had = list(config.get("options", []))
    exp = load_experience(lib, run_id)
    # Where each subtask can start, from the agent's own experience: the handovers of its
    # recorded episodes (or, for a run that recorded none, states its own options reach).
    probes = [
        NeuralOption(nm, actor, initiation=sub.initiation, termination=sub.termination,
                     abstraction=abs_, lift=lift)
        for sub, nm in zip(split.subtasks, names_out, strict=True)
    ]  # fmt: skip
    source = "recorded handovers" if exp is not None and exp.has_states else "option walk"
    starts_of: list[list[StartState]] = []
    calib_of: list[list[StartState]] = []
    for probe in probes:
        ready = _ready(probe)
        if source == "recorded handovers":
            assert exp is not None
            ev = experience_starts(env, task, exp, ready, split="eval", cap=st.eval_worlds,
                                   seed=st.seed)  # fmt: skip
            cal = experience_starts(env, task, exp, ready, split="calib",
                                    cap=max(5, st.eval_worlds // 3), seed=st.seed + 1)  # fmt: skip
        else:
            ev = walk_starts(lib, env, task, had, ready, worlds=st.eval_worlds, seed=st.seed,
                             world_seed_base=st.world_seed_base)  # fmt: skip
            cal = walk_starts(lib, env, task, had, ready, worlds=max(5, st.eval_worlds // 3),
                              seed=st.seed + 1, world_seed_base=st.world_seed_base + 500_000)  # fmt: skip
        starts_of.append(ev)
        calib_of.append([s for s in cal if s.kind == "training"])
    starts = [s for group in starts_of for s in group]
    distilled: dict[str, Any] | None = None
    if abstraction != "none":
        # The base network read raw observations; the option reads abstracted ones. It is
        # distilled on states the agent visited: its recorded visits and segment ends, and the
        # base network's own runs from the handovers.
        from optlib.annexation.distill import distill

        extra = [segments.end_obs]
        if exp is not None and len(exp.visited_obs):
            extra.append(exp.visited_obs)
        actor, distilled = distill(
            actor,
            abs_,
            env=env,
            task=task,
            starts=[s for s in starts if s.kind == "training"],
            extra_obs=np.concatenate(extra),
            seed=st.seed,
        )
    plans: list[AnnexPlan] = []
    problems: list[str] = []
    skipped: list[str] = []  # unreliable subtasks are left out; the others may still land
    for j, (sub, nm) in enumerate(
        zip(progress(split.subtasks, desc="annex: evaluate"), names_out, strict=True)
    ):
        starts, calib = starts_of[j], calib_of[j]
        opt = NeuralOption(
            nm,
            actor,
            initiation=sub.initiation,
            termination=sub.termination,
            abstraction=abs_,
            max_steps=sub.max_steps,
            greedy=st.greedy,
            seed=st.seed,
            lift=lift,
            mask_repeated_noop=bool(config.get("mask_repeated_noop", False)),
            back_moves=_back_moves(config),
            symmetries=arch.get("symmetries"),
        )
        if not st.greedy and st.temperatures:
            opt.temperature, calibration = _calibrate_temperature(
                env, task, opt, calib, st.temperatures
            )
        else:
            calibration = {}
        opt.seed(st.seed)
        evaluation = evaluate_option(env, task, opt, starts)
        evaluation["temperature"] = {"chosen": opt.temperature, "calibration": calibration}
        succ = evaluation["training_starts"]["success"]
        if not (isinstance(succ, float) and succ >= st.min_success):
            skipped.append(
                f"option {nm!r} ({sub.effect_text()}) succeeds from "
                f"{'no' if not np.isfinite(succ) else f'{succ:.0%} of its'} training starts "
                f"(< {st.min_success:.0%}); not annexed"
            )
            continue
        matches = behaviour_matches(lib, env, task, opt, starts, exclude=hidden)
        dup = next((m for m in matches if m["agreement"] >= st.duplicate_threshold), None)
        new_version_of = None
        if dup is not None:
            if not force:
                problems.append(
                    f"option {nm!r} ({sub.effect_text()}) behaves like {dup['ref']} on "
                    f"{dup['agreement']:.0%} of {dup['n']} start states: a near-duplicate "
                    "(use --force to add it as a new version of that option)"
                )
                continue
            new_version_of = dup["name"]
            opt.name = dup["name"]
        desc = (
            f"Annexed from run {run_id} ({env}/{task}): {sub.effect_text()}"
            f" [abstraction {abstraction}]"
        )
        usage_rows, usage_info = (
            experience_labels(lib, env, opt, run_id, runs=label_runs) if usage else ([], None)
        )
        opt.seed(st.seed)
        plans.append(
            AnnexPlan(
                name=opt.name,
                subtask=sub,
                option=opt,
                evaluation=evaluation,
                duplicate=dup,
                description=desc,
                new_version_of=new_version_of,
                extra={"closest": matches[:3], "usage": usage_rows, "usage_info": usage_info},
            )
        )
    if problems:  # near-duplicates: the caller decides (force)
        raise DuplicateOptionError("; ".join(problems))
    if not plans:
        raise AnnexError("; ".join(skipped) or f"run {run_id}: nothing to annex")
    info = {
        "distilled": distilled,
        "skipped": skipped,
        "split": split.summary(),
        "n_start_states": sum(len(g) for g in starts_of),
        "start_source": source,
    }
    return run, plans, info


def _back_moves(config: dict[str, Any]) -> list[int] | None:
    """The move-back table a run trained with ``mask_backtrack`` masks by (its env family's)."""
    if not config.get("mask_backtrack"):
        return None
    from optlib.envs.catalog import reverse_moves

    return [int(b) for b in reverse_moves(str(config.get("env", "craftworld")))]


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


def annex(
    lib: Any,
    run_id: int,
    *,
    name: str | None = None,
    abstraction: str = "none",
    force: bool = False,
    settings: AnnexSettings | None = None,
    fit_key: bool = True,
    on_stage: Callable[[str], None] | None = None,
    hidden: Sequence[str] = (),
    label_runs: Sequence[int] | None = None,
) -> dict[str, Any]:
    """Package run ``run_id``'s base network as new option version(s); see the module docstring.

    ``label_runs``: the runs whose recorded successful episodes label the new key (a stream
    passes the runs of the tasks it has run so far; default every run of the env that recorded
    its experience).

    Returns a report: the options added (ref, effect, conditions, evaluation, duplicate check,
    key fit) and the split. Raises :class:`AnnexError` / :class:`DuplicateOptionError` /
    :class:`~optlib.core.errors.NotFoundError` before anything is written. ``on_stage`` is
    called with ``"prepared"``, ``"added"`` (inside the transaction, after the options were
    written) and ``"committed"``.
    """
    st = settings or AnnexSettings()
    run, plans, info = prepare(
        lib,
        run_id,
        name=name,
        abstraction=abstraction,
        force=force,
        settings=st,
        usage=fit_key,
        hidden=hidden,
        label_runs=label_runs,
    )
    stage = on_stage or (lambda _s: None)
    stage("prepared")
    config = dict(run.config)
    had = list(config.get("options", []))
    parents = [r for r in (_parent_ref(lib, o) for o in had) if r is not None]
    out_rows = []
    with lib.transaction():
        for p in plans:
            weights = {
                f"{ACTOR_PREFIX}{k}": np.asarray(v, np.float32)
                for k, v in p.option.layers_state().items()
            }
            name_, params = p.option.abstraction.to_spec()
            rec = lib.add(
                p.name,
                env=run.env,
                kind="neural",
                description=p.description,
                abstraction=name_,
                abstraction_params=params,
                action_space={"type": "discrete", "n": p.option.n_actions},
                initiation=p.subtask.initiation.to_spec(),
                termination=p.subtask.termination.to_spec(),
                tags=["annexed", f"task:{run.task}"],
                weights=weights,
                lineage={
                    "parents": parents,
                    "task": run.task,
                    "run_id": int(run.id),
                    "seed": run.seed,
                    "steps": int(run.metrics.get("steps", config.get("total_steps", 0)) or 0),
                    "learner": learner_text(run),
                    "annexed_from": "base_actor",
                    "effect": p.subtask.effect_text(),
                    "segments": p.subtask.support,
                    "start_source": info["start_source"],
                },
                metadata={
                    "max_steps": p.option.max_steps,
                    "greedy": p.option.greedy,
                    "temperature": p.option.temperature,
                    "mask_repeated_noop": p.option.mask_repeated_noop,
                    "back_moves": p.option.back_moves,
                    "evaluation": p.evaluation,
                    "effect": [list(e) for e in p.subtask.effect],
                    "duplicate_check": {
                        "closest": p.extra.get("closest", []),
                        "forced_new_version_of": p.new_version_of,
                    },
                    "architecture": config.get("architecture", {}).get("base_actor", {}),
                    "lift": p.option.lift,
                    "distilled": info["distilled"],
                },
            )
            key = (
                _fit_key(
                    lib,
                    run,
                    rec.ref,
                    p.extra.get("usage", []),
                    top_p=st.key_top_p,
                )
                if fit_key
                else {"fitted": False, "reason": "off"}
            )
            key["usage"] = p.extra.get("usage_info")
            out_rows.append(
                {
                    "ref": rec.ref,
                    "name": rec.name,
                    "version": rec.version,
                    "effect": p.subtask.effect_text(),
                    "support": p.subtask.support,
                    "initiation": p.subtask.initiation.text(),
                    "termination": p.subtask.termination.text(),
                    "initiation_metrics": p.subtask.initiation.metrics,
                    "termination_metrics": p.subtask.termination.metrics,
                    "max_steps": p.option.max_steps,
                    "success_training_starts": p.evaluation["training_starts"]["success"],
                    "success_random_starts": p.evaluation["random_starts"]["success"],
                    "evaluation": p.evaluation,
                    "duplicate_of": p.duplicate["ref"] if p.duplicate else None,
                    "closest": p.extra.get("closest", [])[:1],
                    "key": key,
                }
            )
        stage("added")
        report = {"run": int(run.id), "env": run.env, "task": run.task, "options": out_rows, **info}
        lib.add_run(
            kind="annex",
            env=run.env,
            task=run.task,
            config={
                "run": int(run.id),
                "name": name,
                "abstraction": abstraction,
                "force": force,
                "settings": st.__dict__,
            },
            metrics={"options": [r["ref"] for r in out_rows], "split": info["split"]},
            seed=st.seed,
        )
    stage("committed")
    return report


def _parent_ref(lib: Any, name: str) -> str | None:
    try:
        return lib.get(name).ref
    except (NotFoundError, OptlibError):
        return None


def _fit_key(
    lib: Any,
    run: Any,
    ref: str,
    usage: Sequence[tuple[str, int, bool]] = (),
    *,
    rehearse: int = 500,
    top_p: float | None = None,
) -> dict[str, Any]:
    """Fit the new option's key into the env's retrieval index (inside the caller's transaction).

    The examples are OI-HRL's labels from the agent's experience (:func:`experience_labels`):
    a task instance is a positive where a successful episode has the option (or the base
    network doing its subtask) in it, a negative where a successful episode has not. The
    index's other keys and query network stay fixed
    (:func:`~optlib.retrieval.keys.fit_option_key`); ``rehearse`` of the index's training
    instances of other tasks count as negatives (nothing says the option was used there).
    ``top_p``: the p at which the fit's retrieval figures are measured (default the index's).
    """
    from optlib.retrieval.keys import fit_option_key

    examples = [tuple(u) for u in usage]
    try:
        lib.load_index(run.env)
    except NotFoundError as exc:  # no index for the env yet: the option is still annexed
        return {"fitted": False, "reason": str(exc)}
    if not any(u for _, _, u in examples):
        return {"fitted": False, "reason": "no successful recorded episode shows the option"}
    seed = int(run.seed or 0)
    metrics = fit_option_key(lib, run.env, ref, examples, seed=seed, rehearse=rehearse, top_p=top_p)
    return {"fitted": True, **{k: v for k, v in dict(metrics).items() if not k.startswith("_")}}


def _record_dict(rec: Any) -> dict[str, Any]:
    return _as_dict(rec)
