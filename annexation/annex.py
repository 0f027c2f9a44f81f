"""Annexation: package a run's base network as new neural option(s) of the library.

``annex(lib, run_id)`` does, in order (everything before step 6 only reads):

1. loads the run's config, its base actor and its recorded base segments;
2. applies the chosen observation abstraction and learns, from the segments, one subtask per
   effect (:func:`optlib.annexation.segments.learn_subtasks`): initiation, termination and a
   duration cap - splitting when one base network covered two subtasks, refusing when the
   segments show no consistent one;
3. takes start states from the agent's own experience (:mod:`optlib.annexation.starts`, over
   :mod:`optlib.adaptation.experience`):
   *training starts* are the states where the run's high-level policy handed control to its
   base network in its recorded episodes and the new option's learnt initiation holds,
   *random starts* the same states with the agent moved to a random free place (a run that
   recorded no states: where a random walk of the run's own options makes the initiation
   hold). No planner, no recipe, no option the run lacked;
4. evaluates each packaged option from both (success = its termination reached within its cap;
   :mod:`optlib.annexation.evaluate`); the action temperature is chosen on the handovers of
   other episodes;
5. compares its behaviour on those start states with every option of the env in the library
   (same persistent-feature change = same behaviour) and refuses a near-duplicate unless
   ``force`` (then a new version of the matching name; a new option under a given ``name``);
6. in ONE transaction: adds the option version(s) with weights, conditions, evaluation and
   lineage, fits each one's key into the env's retrieval index - labelled by OI-HRL's rule,
   whether the option appears in the agent's successful recorded episodes of the runs so far
   (:mod:`optlib.annexation.key`) - and records an ``annex`` run.
   A process killed anywhere in it leaves the library as it was.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from optlib.adaptation.config import stored_field
from optlib.adaptation.experience import load_experience
from optlib.adaptation.neural_option import (
    ACTOR_PREFIX,
    Abstraction,
    NeuralOption,
)
from optlib.adaptation.noop import option_rules
from optlib.annexation.errors import AnnexError, DuplicateOptionError
from optlib.annexation.evaluate import (
    _calibrate_temperature,
    behaviour_matches,
    duplicate_text,
    evaluate_option,
    same_run_twin,
)
from optlib.annexation.hooks import _gate_visible, _lift_held
from optlib.annexation.key import _fit_key, experience_labels
from optlib.annexation.segments import (
    Segments,
    Subtask,
    effect_mask,
    feature_names,
    landing_names,
    learn_subtasks,
)
from optlib.annexation.starts import StartState, _ready, experience_starts, walk_starts
from optlib.core.errors import InvalidInputError, NotFoundError, OptlibError
from optlib.core.jsonable import to_jsonable
from optlib.core.progress import progress
from optlib.envs.abstraction import abstraction_names

# The names come from the env layer's registry, so a newly registered abstraction is annexable.
ABSTRACTIONS = tuple(abstraction_names())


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
    if not config.get("base", False):  # an index fit or an annex has no base in its config
        why = "trained no base network (base=False)" if "base" in config else "is no training run"
        raise AnnexError(f"run {run_id} ({run.kind}) {why}: nothing to annex")
    names = set(run.artifacts)
    for need in ("base_actor", "base_segments"):
        if need not in names:
            raise AnnexError(f"run {run_id} has no {need!r} artifact (was it evaluated?)")
    actor = lib.run_artifact(run_id, "base_actor")
    segments = Segments.from_arrays(lib.run_artifact(run_id, "base_segments"))
    return run, config, actor, segments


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
    steps = int(run.metrics.get("steps", stored_field(cfg, "run.total_steps", 0)) or 0)
    return f"rl ({run.kind} run, {steps} steps)"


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
    skip_duplicates: bool = False,
) -> tuple[Any, list[AnnexPlan], dict[str, Any]]:
    """Steps 1-5 of :func:`annex` (read-only): the options to add, or an :class:`AnnexError`.

    ``usage``: also label task instances for the key from the agent's successful episodes
    (:func:`~optlib.annexation.key.experience_labels`, over ``label_runs``: default every run of the env in the
    library that recorded its experience).
    ``hidden``: library options to treat as absent in the duplicate check (a stream's removed
    options: the library it simulates does not have them).
    ``skip_duplicates``: leave a near-duplicate subtask out (the library already does it) and
    annex the others, instead of refusing the whole run (a stream; ``force`` wins)."""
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
                             run_seed=run.seed or 0)  # fmt: skip
            cal = walk_starts(lib, env, task, had, ready, worlds=max(5, st.eval_worlds // 3),
                              seed=st.seed + 1, run_seed=run.seed or 0, purpose="calib")  # fmt: skip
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
            **option_rules(config),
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
        twin = same_run_twin(lib, env, run_id, sub.effect, abstraction, exclude=hidden)
        skip = twin is not None and not force  # refused by provenance: no behaviour runs
        matches = [] if skip else behaviour_matches(lib, env, task, opt, starts, exclude=hidden)
        dup = twin or next((m for m in matches if m["agreement"] >= st.duplicate_threshold), None)
        new_version_of = None
        if dup is not None:
            if not force:
                why = f"option {nm!r} ({sub.effect_text()}) " + duplicate_text(dup, run_id)
                if skip_duplicates:
                    skipped.append(f"{why}; not annexed")
                else:
                    problems.append(
                        f"{why} (force=True, --force: add it as a new version of that option)"
                    )
                continue
            if name is None or name == dup["name"]:  # else a given name wins: a new option
                new_version_of = opt.name = dup["name"]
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
    fresh = [p for p in plans if p.new_version_of is None]
    landed = landing_names([p.name for p in fresh], name, lib.exists, force)
    for p, nm in zip(fresh, landed, strict=True):
        p.name = p.option.name = nm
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
    skip_duplicates: bool = False,
) -> dict[str, Any]:
    """Package run ``run_id``'s base network as new option version(s); see the module docstring.

    ``label_runs``: the runs whose recorded successful episodes label the new key (a stream
    passes the runs of the tasks it has run so far; default every run of the env that recorded
    its experience). ``skip_duplicates``: see :func:`prepare`.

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
        skip_duplicates=skip_duplicates,
    )
    stage = on_stage or (lambda _s: None)
    stage("prepared")
    config = dict(run.config)
    steps = int(run.metrics.get("steps", stored_field(config, "run.total_steps", 0)) or 0)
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
                    "steps": steps,
                    "learner": learner_text(run),
                    "annexed_from": "base_actor",
                    "effect": p.subtask.effect_text(),
                    "segments": p.subtask.support,
                    "start_source": info["start_source"],
                    "replaces": lib.get(p.new_version_of).ref if p.new_version_of else None,
                },
                metadata={
                    "max_steps": p.option.max_steps,
                    "greedy": p.option.greedy,
                    "temperature": p.option.temperature,
                    "mask_repeated_noop": p.option.mask_repeated_noop,
                    "back_moves": p.option.back_moves,
                    "move_offsets": p.option.move_offsets,
                    "revisit": p.option.revisit,
                    "mask_tried": p.option.mask_tried,
                    # NaN (no start the option could begin from) is stored as null
                    "evaluation": to_jsonable(p.evaluation),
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
