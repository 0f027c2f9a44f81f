"""Annexation: package a run's base network as new neural option(s) of the library.

``annex(lib, run_id)`` does, in order (everything before step 6 only reads):

1. loads the run's config, its base actor and its recorded base segments;
2. applies the chosen observation abstraction and learns, from the segments, one subtask per
   effect (:func:`optlib.annexation.segments.learn_subtasks`): initiation, termination and a
   duration cap - splitting when one base network covered two subtasks, refusing when the
   segments show no consistent one;
3. samples start states of the run's task from fresh worlds: *training starts* are where the
   task's recipe reaches an option the run did not have (where the base network took over in
   training), *random starts* are the same worlds with the agent moved to a random free cell;
4. evaluates each packaged option from both (success = its termination reached within its cap);
5. compares its behaviour on those start states with every option of the env in the library
   (same persistent-feature change = same behaviour) and refuses a near-duplicate unless
   ``force`` (then the new option becomes a new version of the matching name);
6. in ONE transaction: adds the option version(s) with weights, conditions, evaluation and
   lineage, fits each one's key into the env's retrieval index, and records an ``annex`` run.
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


def sample_start_states(
    env: str,
    task: str,
    had: Sequence[str],
    *,
    worlds: int,
    seed: int,
    world_seed_base: int = 900_000,
) -> list[StartState]:
    """Training and random start states of ``task``'s missing subtasks on fresh worlds.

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
    if env == "kitchen":  # objects that merely left the view did not change
        g = _gate_visible(Segments(np.asarray(start_obs)[None], np.asarray(end)[None], [0]))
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


def usage_examples(
    env: str,
    option: NeuralOption,
    *,
    max_tasks: int | None = None,
    worlds: int = 2,
    pairs: Sequence[tuple[str, int]] = (),
    tries: int = 3,
    seed: int = 0,
    world_seed_base: int = 700_000,
) -> tuple[list[tuple[str, int, bool]], dict[str, Any]]:
    """Task instances labelled by whether ``option`` can do one of their recipe's steps.

    Retrieval's index learns from the planner's recipes; a new option is not in any recipe, so
    it is labelled the same way by behaviour: walk each instance's recipe with the env's
    pre-encoded options and, at every step where the new option can start, run both from that
    state - an instance is a positive when the new option reaches its own termination making
    exactly the change the recipe's step makes (e.g. a Mug put on the CounterTop by an option
    learnt with a Bottle). A learned option samples its actions, so it gets ``tries`` runs per
    step (one failed run would label a use of the skill as a non-use).

    The instances: ``worlds`` worlds of every task of the env (``max_tasks``: a random subset
    of that many), plus ``pairs`` (e.g. the retrieval index's own training instances, see
    :func:`optlib.retrieval.index.rehearsal_pairs`, so that none of them is taken for a
    negative where the option is in fact used).
    """
    from optlib.envs.catalog import family
    from optlib.envs.smdp import SMDPEnv

    api = family(env)
    rng = np.random.default_rng(seed)
    tasks = list(api.task_names())
    if max_tasks is not None and len(tasks) > max_tasks:
        tasks = [tasks[i] for i in sorted(rng.choice(len(tasks), max_tasks, replace=False))]
    todo = [(t, world_seed_base + seed * 1000 + w) for t in tasks for w in range(worlds)]
    todo = list(dict.fromkeys([*todo, *((str(t), int(s)) for t, s in pairs)]))
    mask: np.ndarray | None = None
    out: list[tuple[str, int, bool]] = []
    hits: dict[str, str] = {}
    steps: dict[str, int] = {}
    envs: dict[str, Any] = {}
    for task, wseed in progress(todo, desc="annex: usage"):
        inner = envs.get(task) or envs.setdefault(task, api.make_env(task))
        SMDPEnv(inner, [], mode="teleport", base=True).reset(seed=wseed)
        u = inner.unwrapped
        plans = api.plan(task, u.state)
        used = False
        for step in plans[0] if plans else []:
            pre = api.make_option(step)
            if option.can_start(u.state):
                st = StartState(u.snapshot(), np.array(u.state.obs), wseed, "usage")
                if mask is None:
                    mask = effect_mask(env, len(st.obs))
                ran2, end2, _ = _run_option(env, task, st, pre)
                theirs = _outcome(env, st.obs, end2, mask) if ran2 else None
                for _ in range(max(1, tries) if theirs else 0):
                    ran, end, reached = _run_option(env, task, st, option)
                    if ran and reached and _outcome(env, st.obs, end, mask) == theirs:
                        used = True
                        break
                if used:
                    hits.setdefault(task, step)
                    steps[step] = steps.get(step, 0) + 1
                    break
            if not pre.can_start(u.state):
                break
            res = u.teleport(pre)
            if res.terminated or res.truncated:
                break
        out.append((task, wseed, used))
    for e in envs.values():
        e.close()
    named = set(api.task_names())
    info = {
        "instances": len(out),
        "positives": int(sum(u for _, _, u in out)),
        "positive_tasks": len(hits),
        "steps": dict(sorted(steps.items())),
        # the env's named tasks where it does a step (generated composites only counted)
        "tasks": {t: f"does {s}" for t, s in sorted(hits.items()) if t in named},
    }
    return out, info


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
) -> tuple[Any, list[AnnexPlan], dict[str, Any]]:
    """Steps 1-5 of :func:`annex` (read-only): the options to add, or an :class:`AnnexError`.

    ``usage``: also label other tasks' instances for the key (:func:`usage_examples`).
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
    if env == "kitchen":
        segments_fx = _gate_visible(segments)
    else:
        segments_fx = segments
    segs = segments_fx.map_obs(abs_) if abstraction != "none" else segments_fx
    names = abs_.feature_names(raw_names)
    lift = None
    if abstraction == "held-object":
        segs, names, lift = _lift_held(segments_fx, segs, names)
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
    starts = sample_start_states(
        env, task, had, worlds=st.eval_worlds, seed=st.seed, world_seed_base=st.world_seed_base
    )
    # Separate worlds to choose the action temperature on (the reported figures stay unbiased).
    calib = [
        s
        for s in sample_start_states(
            env,
            task,
            had,
            worlds=max(5, st.eval_worlds // 3),
            seed=st.seed + 1,
            world_seed_base=st.world_seed_base + 500_000,
        )
        if s.kind == "training"
    ]
    distilled: dict[str, Any] | None = None
    if abstraction != "none":
        # The base network read raw observations; the option reads abstracted ones.
        from optlib.annexation.distill import distill

        actor, distilled = distill(
            actor,
            abs_,
            env=env,
            task=task,
            starts=starts,
            extra_obs=segments.end_obs,
            seed=st.seed,
        )
    # The index's rehearsal instances are labelled by behaviour too (not assumed negatives).
    reh_pairs = _rehearsal_pairs(lib, env) if usage else None
    plans: list[AnnexPlan] = []
    problems: list[str] = []
    skipped: list[str] = []  # unreliable subtasks are left out; the others may still land
    for sub, nm in zip(progress(split.subtasks, desc="annex: evaluate"), names_out, strict=True):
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
            usage_examples(env, opt, pairs=reh_pairs or (), seed=st.seed) if usage else ([], None)
        )
        if usage_info is not None:
            usage_info["rehearsal_labelled"] = reh_pairs is not None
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
        "n_start_states": len(starts),
        "missing": _missing(env, task, had, starts),
    }
    return run, plans, info


def _back_moves(config: dict[str, Any]) -> list[int] | None:
    """The move-back table a run trained with ``mask_backtrack`` masks by (its env family's)."""
    if not config.get("mask_backtrack"):
        return None
    from optlib.envs.catalog import reverse_moves

    return [int(b) for b in reverse_moves(str(config.get("env", "craftworld")))]


def _rehearsal_pairs(lib: Any, env: str) -> list[tuple[str, int]] | None:
    """The env index's rehearsal instances (``None`` when the env has no index yet)."""
    from optlib.retrieval.index import rehearsal_pairs

    try:
        return rehearsal_pairs(lib, env)
    except NotFoundError:
        return None


def _missing(env: str, task: str, had: Sequence[str], starts: Sequence[StartState]) -> list[str]:
    from optlib.envs.catalog import family

    api = family(env)
    try:
        env_ = api.make_env(task)
        env_.reset(seed=starts[0].seed if starts else 0)
        plan = api.plan(task, env_.unwrapped.state)
    except OptlibError:
        return []
    return [o for o in (plan[0] if plan else []) if o not in set(had)]


def _gate_visible(segments: Segments) -> Segments:
    """Kitchen: an object's row counts only where the object is in view at both ends.

    A Kitchen observation zeroes the row of every object out of view, so an object that merely
    left the field of view would look as if it lost its attributes and its place. Rows of
    objects not visible at a segment's start and end are cleared at both (isPickedUp kept: the
    held object is always in view), so that only real changes remain effects.
    """
    from optlib.envs.kitchen.spec import N_ATTRS, N_OBJECTS, PICKED

    rows, cols = N_OBJECTS, N_ATTRS + N_OBJECTS
    visible_col = 8  # the "visible" attribute column (docs/envs/kitchen.md)
    s = segments.start_obs.reshape(len(segments), rows, cols).copy()
    e = segments.end_obs.reshape(len(segments), rows, cols).copy()
    hidden = (s[:, :, visible_col] < 0.5) | (e[:, :, visible_col] < 0.5)
    keep_cols = np.ones(cols, dtype=bool)
    keep_cols[PICKED] = False
    for a in (s, e):
        sub = a[:, :, keep_cols]
        sub[hidden] = 0
        a[:, :, keep_cols] = sub
    return Segments(
        s.reshape(len(segments), -1),
        e.reshape(len(segments), -1),
        segments.lengths,
        dict(segments.extra),
    )


def _lift_held(
    raw: Segments, abstract: Segments, names: list[str]
) -> tuple[Segments, list[str], dict[str, Any]]:
    """Add the raw row of the object held at each segment's start as ``held.*`` features.

    Over the held-object abstraction the held object is anonymous (its row and containment
    column are cleared while it is held), so what happens to it - e.g. it ends on the
    CounterTop - shows up on its own row only, object by object. The lifted row states it for
    "the object held at the start", whatever it is; the held object's own row and column are
    left out of the abstract part so that the effect is not counted twice.
    """
    from optlib.envs.kitchen.spec import N_ATTRS, N_OBJECTS, PICKED

    rows, cols = N_OBJECTS, N_ATTRS + N_OBJECTS
    s_raw = raw.start_obs.reshape(len(raw), rows, cols)
    e_raw = raw.end_obs.reshape(len(raw), rows, cols)
    held = np.where(s_raw[:, :, PICKED].max(1) > 0.5, s_raw[:, :, PICKED].argmax(1), -1)
    a_s = abstract.start_obs.reshape(len(raw), rows, cols).copy()
    a_e = abstract.end_obs.reshape(len(raw), rows, cols).copy()
    lift_s = np.zeros((len(raw), cols), np.float32)
    lift_e = np.zeros((len(raw), cols), np.float32)
    for i, h in enumerate(held):
        if h < 0:
            continue
        lift_s[i], lift_e[i] = s_raw[i, h], e_raw[i, h]
        for a in (a_s, a_e):
            a[i, h, :] = 0
            a[i, :, N_ATTRS + h] = 0
    start = np.concatenate([a_s.reshape(len(raw), -1), lift_s], axis=1)
    end = np.concatenate([a_e.reshape(len(raw), -1), lift_e], axis=1)
    row_names = [n.split(".", 1)[1] for n in names[cols : 2 * cols]]  # the 2nd object's row
    out_names = [*names, *(f"held.{n}" for n in row_names)]
    lift = {"type": "held", "rows": rows, "cols": cols, "picked": PICKED}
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
) -> dict[str, Any]:
    """Package run ``run_id``'s base network as new option version(s); see the module docstring.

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
                    "annexed_from": "base_actor",
                    "effect": p.subtask.effect_text(),
                    "segments": p.subtask.support,
                    "missing": info["missing"],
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
                    rehearse=0
                    if (p.extra.get("usage_info") or {}).get("rehearsal_labelled")
                    else 500,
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

    Positives: the task instances the run trained and was evaluated on (its env seeds), and the
    instances where the option does one of the recipe's steps (:func:`usage_examples`, on every
    task of the env and on the index's own training instances; the others there are
    negatives). The index's other keys and query network stay fixed
    (:func:`~optlib.retrieval.index.fit_option_key`); ``rehearse`` further training instances
    of the index are assumed negatives (0 when ``usage`` labelled them by behaviour already).
    ``top_p``: the p at which the fit's retrieval figures are measured (default the index's).
    """
    from optlib.retrieval.index import fit_option_key

    cfg = dict(run.config)
    seed, n = int(run.seed or 0), int(cfg.get("num_envs", 10))
    examples = [tuple(u) for u in usage]  # instances where it does (or not) a recipe's step
    examples += [(run.task, seed * 1000 + i) for i in range(n)]
    examples += [(run.task, seed * 1000 + 500 + i) for i in range(n)]
    try:
        lib.load_index(run.env)
    except NotFoundError as exc:  # no index for the env yet: the option is still annexed
        return {"fitted": False, "reason": str(exc)}
    metrics = fit_option_key(lib, run.env, ref, examples, seed=seed, rehearse=rehearse, top_p=top_p)
    return {"fitted": True, **{k: v for k, v in dict(metrics).items() if not k.startswith("_")}}


def _record_dict(rec: Any) -> dict[str, Any]:
    return _as_dict(rec)
