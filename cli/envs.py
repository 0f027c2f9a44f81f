"""``optlib envs ...`` (tasks, options, plans, a rendered world) and ``optlib bench env``."""

from __future__ import annotations

import click

from optlib.cli._checks import check_png, count, int_list
from optlib.cli._common import emit_json, emit_table, json_option
from optlib.cli.bench import bench
from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.core.limits import MAX_BATCH, MAX_EPISODES, MAX_SEED, MAX_STEPS
from optlib.envs.catalog import check_task, families, family


def _family(name: str):
    try:
        return family(name)
    except ModuleNotFoundError:
        raise NotFoundError(f"env {name!r} is not available in this install yet") from None


def _task(api, task: str) -> None:
    """An unknown task fails now, in one line (Kitchen also takes generated ones)."""
    check_task(api, task)


_ENV = click.option(
    "--env", "env_name", required=True, metavar="NAME", help=f"One of: {', '.join(families())}."
)
# what only CraftWorld's code draws and plays, and what only a family with a primitive
# search (its optional shortest_steps hook) can answer: the help lists no family it refuses
_CRAFTWORLD = click.option(
    "--env", "env_name", required=True, metavar="NAME", help="craftworld (the only family)."
)
_SEARCHABLE = click.option(
    "--env",
    "env_name",
    required=True,
    metavar="NAME",
    help="A family with a primitive search (its shortest_steps hook): of the built-ins, "
    "craftworld.",
)
_SEED = click.option(
    "--seed", default=0, show_default=True, type=count(0, MAX_SEED), help="World seed."
)


@click.group("envs")
def envs() -> None:
    """Environments: their tasks, pre-encoded options and planner."""


@envs.command("tasks")
@_ENV
@json_option
def tasks_cmd(env_name: str, as_json: bool) -> None:
    """List the tasks of an env family."""
    api = _family(env_name)
    names = api.task_names()
    if as_json:
        emit_json({"env": api.FAMILY, "gym_id": getattr(api, "GYM_ID", None), "tasks": names})
    else:
        emit_table([{"task": t} for t in names])


@envs.command("options")
@_ENV
@json_option
def options_cmd(env_name: str, as_json: bool) -> None:
    """List the pre-encoded options of an env family (their library rows)."""
    api = _family(env_name)
    rows = api.option_specs()
    if as_json:
        emit_json(rows)
    else:
        emit_table(rows, ["name", "kind", "description"])


@envs.command("plan")
@_ENV
@click.option("--task", required=True, help="Task (goal) name.")
@_SEED
@json_option
def plan_cmd(env_name: str, task: str, seed: int, as_json: bool) -> None:
    """Option sequences that solve TASK in the world of SEED (shortest first)."""
    api = _family(env_name)
    env = api.make_env(task)
    env.reset(seed=seed)
    plans = api.plan(task, env.unwrapped.state)
    if as_json:
        emit_json({"env": api.FAMILY, "task": task, "seed": seed, "plans": plans})
    else:
        emit_table([{"plan": i, "options": " ".join(p)} for i, p in enumerate(plans)])


@envs.command("render")
@_ENV
@click.option("--task", required=True, help="Task (goal) name.")
@_SEED
def render_cmd(env_name: str, task: str, seed: int) -> None:
    """Print the start world of TASK for SEED as text."""
    api = _family(env_name)
    try:
        env = api.make_env(task, render_mode="ansi")
    except TypeError:  # a plugin family whose env takes no render_mode
        raise InvalidInputError(f"the {api.FAMILY} env family has no text rendering") from None
    env.reset(seed=seed)
    click.echo(env.render())


@envs.command("figure")
@_CRAFTWORLD
@click.option("--task", required=True, help="Task (goal) name.")
@_SEED
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False), help="PNG path.")
def figure_cmd(env_name: str, task: str, seed: int, out: str) -> None:
    """Save a figure of the planner's sequence played on the world of SEED."""
    api = _family(env_name)
    if api.FAMILY != "craftworld":
        raise NotFoundError(f"no episode figure for env {env_name!r} (craftworld only)")
    _task(api, task)
    path = check_png(out)
    if not path.parent.is_dir():
        raise InvalidInputError(f"--out {out}: folder {path.parent} does not exist")
    from optlib.envs.craftworld.figures import episode_figure

    click.echo(str(episode_figure(task, seed, out)))


@envs.command("returns")
@_CRAFTWORLD
@click.option("--task", "tasks", multiple=True, help="Task (repeatable; default: every task).")
@click.option("--episodes", default=100, show_default=True, type=count(1, MAX_EPISODES))
@click.option(
    "--seed",
    default=0,
    show_default=True,
    type=count(0, MAX_SEED),
    help="First world seed.",
)
@json_option
def returns_cmd(
    env_name: str, tasks: tuple[str, ...], episodes: int, seed: int, as_json: bool
) -> None:
    """R_av (each decision's reward discounted over its own length) of the planner's first sequence (teleport mode) per task."""
    api = _family(env_name)
    if api.FAMILY != "craftworld":
        raise NotFoundError(f"no planner returns for env {env_name!r} (craftworld only)")
    from optlib.envs.craftworld.figures import plan_returns

    tasks = tuple(dict.fromkeys(tasks))  # a task given twice is measured (and printed) once
    for t in tasks:
        _task(api, t)
    rows = [plan_returns(t, episodes, seed) for t in (tasks or api.task_names())]
    if as_json:
        emit_json(rows)
    else:
        emit_table(rows)


@envs.command("optimum")
@_SEARCHABLE
@click.option("--task", "tasks", multiple=True, help="Task (repeatable; default: every task).")
@click.option(
    "--options",
    default=None,
    metavar="A,B,...",
    help="Also the best sequence of these options (teleport mode).",
)
@click.option("--episodes", default=200, show_default=True, type=count(1, MAX_EPISODES))
@json_option
def optimum_cmd(
    env_name: str, tasks: tuple[str, ...], options: str | None, episodes: int, as_json: bool
) -> None:
    """The most any agent can score per task (R_av, the thesis's accounting), over the fresh
    worlds that Table 2's optimum column uses: with a base network (the share of worlds where the
    goal can be reached, and the fastest primitive path's mean length, an exhaustive search) and,
    with --options, of those options' best sequence (an exhaustive search over sequences), beside
    the R_av of the sequences with the best discounted return, which a perfect learner scores
    (the highest and the lowest; and the lowest with those options and a base network, where the
    family's search can tell: the base network handing over to an option as early as a fastest
    path allows)."""
    from optlib.adaptation.experiments import base_return_band, primitive_optimum, teleport_optima
    from optlib.core import args

    api = _family(env_name)
    names = [] if options is None else args.names("--options", options)
    if options is not None and not options.strip():
        raise InvalidInputError("--options '' names no option (leave it out for none)")
    for name in names:
        api.make_option(name)  # an unknown option fails here, before any search
    tasks = tuple(dict.fromkeys(tasks))  # a task given twice is searched (and printed) once
    for task in tasks:
        _task(api, task)  # every task is checked before the first (slow) search
    rows = []
    for task in tasks or api.task_names():
        prim = primitive_optimum(api.FAMILY, task, episodes)
        row = {
            "task": task,
            "shortest_steps": prim["shortest_steps"],
            "primitive": prim["rav"],
        }
        if names:
            row["options"] = ",".join(names)
            optima = teleport_optima(api.FAMILY, task, tuple(names), episodes)
            row["with_options"] = optima["rav"]
            row["with_options_best_return_rav"] = optima["return_rav"]
            row["with_options_best_return_rav_low"] = optima["return_rav_low"]
            if hasattr(api, "finishing_legs"):
                band = base_return_band(api.FAMILY, task, tuple(names), episodes)
                row["with_options_and_base_best_return_rav_low"] = band["return_rav_low"]
        rows.append(row)
    if as_json:
        emit_json(rows)
    else:
        emit_table(rows)


@bench.command("env")
@click.option(
    "--env",
    "env_name",
    default="craftworld",
    show_default=True,
    metavar="NAME",
    help=f"One of: {', '.join(families())}.",
)
@click.option("--task", default=None, help="Task to time (default: the family's choice).")
@click.option(
    "--steps",
    default=200_000,
    show_default=True,
    type=count(1, MAX_STEPS),
    help="Steps per figure.",
)
@click.option(
    "--sizes",
    default=None,
    help=f"Batch sizes (comma list, each at most {MAX_BATCH}; default: the family's own, "
    "craftworld and kitchen 1,64,1024; refused for a family with no batched env).",
)
@click.option("--seed", default=0, show_default=True, type=count(0, MAX_SEED))
@json_option
def bench_env(
    env_name: str, task: str | None, steps: int, sizes: str | None, seed: int, as_json: bool
) -> None:
    """Steps/s with observations: the single env, and the batched env at each size."""
    from optlib.envs.bench import bench_single

    api = _family(env_name)
    hook = getattr(api, "bench", None)  # optional (envs.contract.OPTIONAL): else the single env
    run = hook if callable(hook) else lambda **kw: bench_single(api, **kw)
    kwargs: dict = {"steps": steps, "seed": seed}
    if sizes is not None:  # else the family's own (a family with no batched env refuses them)
        kwargs["sizes"] = int_list("--sizes", sizes, 1, MAX_BATCH)
    if task is not None:
        kwargs["task"] = task
    result = run(**kwargs)
    if as_json:
        emit_json(result)
        return
    rows = [{"setting": "single", "steps_per_s": result["single"]["steps_per_s"]}]
    rows += [
        {"setting": f"batched x{b['num_envs']}", "steps_per_s": b["steps_per_s"]}
        for b in result["batched"]
    ]
    if "teleport_options_per_s" in result:
        rows.append(
            {"setting": "teleported options", "steps_per_s": result["teleport_options_per_s"]}
        )
    emit_table(rows)
    if result.get("smdp_batched"):  # the SMDP layer: batched against as many single envs
        emit_table(
            [
                {
                    "smdp worlds": b["num_envs"],
                    "single decisions/s": b["single_decisions_per_s"],
                    "batched decisions/s": b["batched_decisions_per_s"],
                    "batched / single": b["batched_over_single"],
                }
                for b in result["smdp_batched"]
            ]
        )
    click.echo(_targets_line(result))


def _targets_line(result: dict) -> str:
    """``targets: single >= 30000 steps/s met; ...`` (a family may set none)."""
    met = result.get("meets_targets") or {}
    if not met:
        return "targets: none set for this family"
    targets = result.get("targets") or {}
    parts = [
        f"{name} >= {targets.get(f'{name}_steps_per_s', '?')} steps/s {'met' if ok else 'NOT met'}"
        for name, ok in met.items()
    ]
    return "targets: " + "; ".join(parts)


def register(cli: click.Group) -> None:
    cli.add_command(envs)
