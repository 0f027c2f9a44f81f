"""``optlib train``: train the augmented agent over options (+ base network), store the runs;
``optlib bench train``: training speed against Stable-Baselines3's A2C."""

from __future__ import annotations

from typing import Any

import click

from optlib.adaptation.config import DEFAULT_PRESET
from optlib.cli._checks import TOP_P, check_out_dir, count
from optlib.cli._common import (
    db_option,
    db_path,
    emit_json,
    emit_table,
    json_option,
)
from optlib.core.errors import InvalidInputError
from optlib.core.limits import MAX_REPEATS, MAX_SEED, MAX_SEEDS, MAX_STEPS, MAX_WORKERS
from optlib.envs.catalog import families
from optlib.retrieval.topp import TRAIN_TOP_P

FLAG_FIELDS = {
    "env": "--env",
    "task": "--task",
    "options": "--options",
    "run.seed": "--seed-start",
}
"""Config fields that have their own flag: ``--set`` of them would be overridden or conflict."""


def parse_overrides(pairs: tuple[str, ...]) -> dict[str, Any]:
    """``--set key=value`` pairs as config overrides by dotted name (``sil.batch=32``; the flat
    names of ``adaptation.config.FLAT_NAMES`` are accepted too), values parsed as YAML
    scalars."""
    import yaml

    from optlib.adaptation.config import dotted_name, field_type

    out: dict[str, Any] = {}
    for pair in pairs:
        if "=" not in pair:
            raise InvalidInputError(f"--set {pair!r}: expected key=value")
        key, value = pair.split("=", 1)
        key = key.strip().replace("-", "_")
        name = dotted_name(key)
        if name is None:
            raise InvalidInputError(f"--set {key!r}: no such config field")
        if name in FLAG_FIELDS:
            raise InvalidInputError(f"--set {key}: use {FLAG_FIELDS[name]} instead")
        try:
            parsed = yaml.safe_load(value)
        except yaml.YAMLError as exc:  # [1, {a: 1, a tab, a tag: one line, not a traceback
            why = str(getattr(exc, "problem", None) or type(exc).__name__)
            raise InvalidInputError(f"--set {key}={value!r}: not a value ({why})") from None
        # YAML 1.1 reads "5e-5" as a string: coerce to the field's declared type (as written:
        # ``float | None``, ``int``, ...; the module uses ``from __future__ import annotations``).
        kind = field_type(name)
        if parsed is None and "None" in kind:
            pass
        elif kind.startswith("float"):
            try:
                parsed = float(parsed)
            except (TypeError, ValueError):
                raise InvalidInputError(f"--set {key}={value}: expected a number") from None
        elif kind.startswith("bool") and not isinstance(parsed, bool):
            raise InvalidInputError(f"--set {key}={value}: expected true or false")
        elif kind.startswith("int") and (not isinstance(parsed, int) or isinstance(parsed, bool)):
            raise InvalidInputError(f"--set {key}={value}: expected an integer")
        out.pop(name, None)
        out[name] = parsed
    return out


def config_overrides(preset: str, pairs: tuple[str, ...], env: str) -> dict[str, Any]:
    """``--preset`` then ``--set`` pairs, as one dict of config overrides for ``env``."""
    from optlib.adaptation.config import preset as preset_overrides

    out = preset_overrides(preset, env)
    out.update(parse_overrides(pairs))
    return out


def _needs_library(env: str, names: list[str]) -> bool:
    """Whether some option name is not one the env family ships (a learned option's ref)."""
    from optlib.envs.catalog import family

    shipped = set(family(env).option_names())
    return any(n not in shipped for n in names)


@click.command("train")
@click.option("--env", "env", required=True, help=f"Env family: one of {', '.join(families())}.")
@click.option("--task", required=True, help="Task of the env family (e.g. plank).")
@click.option(
    "--options", default=None, help="Comma-separated option names (e.g. get_wood,get_iron)."
)
@click.option("--retrieve", is_flag=True, help="Retrieve the options from the library's index.")
@click.option("--top-p", type=TOP_P, default=None, help="Top-p of --retrieve.  [default: 0.9]")
@click.option("--base/--no-base", default=True, show_default=True, help="Add the base network.")
@click.option(
    "--mode",
    type=click.Choice(["teleport", "primitive"]),
    default="teleport",
    show_default=True,
    help="How options run.",
)
@click.option(
    "--base-reward",
    type=click.Choice(["shaping", "thesis", "true"]),
    default="shaping",
    show_default=True,
    help="Base reward rule.",
)
@click.option(
    "--offpolicy", is_flag=True, help="Intra-option off-policy base learning (primitive mode)."
)
@click.option("--relocate", is_flag=True, help="Move the agent to a random cell after each option.")
@click.option(
    "--steps",
    type=count(1, MAX_STEPS),
    default=None,
    help="Training steps (default: the env's thesis budget).",
)
@click.option(
    "--seeds", type=count(1, MAX_SEEDS), default=1, show_default=True, help="Number of seeds."
)
@click.option(
    "--seed-start",
    type=count(0, MAX_SEED),
    default=0,
    show_default=True,
    help="First seed (seeds S0..S0+S-1).",
)
@click.option(
    "--workers",
    type=count(1, MAX_WORKERS),
    default=None,
    help="Parallel worker processes (default: min(seeds, CPUs)).",
)
@click.option(
    "--executor",
    type=click.Choice(["process", "ray"]),
    default="process",
    show_default=True,
    help="Where seeds run (ray: a Ray cluster).",
)
@click.option(
    "--out", "out", default=None, help="Directory for logs, checkpoints and the curve PNG."
)
@click.option("--resume", is_flag=True, help="Continue the checkpoints in --out.")
@click.option(
    "--preset",
    default=DEFAULT_PRESET,
    show_default=True,
    help="Named config overrides: default (the best agent measured), tuned, or thesis (the "
    "thesis's settings exactly; see docs/adaptation.md).",
)
@click.option(
    "--set",
    "overrides",
    multiple=True,
    metavar="KEY=VALUE",
    help="Any config field, by its dotted name (sil.batch=32) or its flat one (sil_batch=32).",
)
@click.option("--no-store", is_flag=True, help="Do not record the runs in the library.")
@db_option
@json_option
def train_cmd(
    env: str,
    task: str,
    options: str | None,
    retrieve: bool,
    top_p: float | None,
    base: bool,
    mode: str,
    base_reward: str,
    offpolicy: bool,
    relocate: bool,
    steps: int | None,
    seeds: int,
    seed_start: int,
    workers: int | None,
    executor: str,
    out: str | None,
    resume: bool,
    preset: str,
    overrides: tuple[str, ...],
    no_store: bool,
    db: str | None,
    as_json: bool,
) -> None:
    """Train the augmented agent; print each seed's final mean episode reward and the steps at
    which it first reached 0.9 of it. A stored run with the base network also records its
    trained agent's own episodes (eval_episodes of them): what `optlib annex` starts from."""
    import optlib
    from optlib.cli._common import check_db_path
    from optlib.core import args

    check_out_dir(out)
    if options is not None and retrieve:
        raise InvalidInputError("give --options or --retrieve, not both")
    names = None if options is None else args.names("--options", options)
    if top_p is not None and not retrieve:
        raise InvalidInputError("--top-p is the cut of --retrieve: give --retrieve too")
    top_p = TRAIN_TOP_P if top_p is None else top_p
    path = db_path(db)
    if retrieve or not no_store or _needs_library(env, names or []):
        check_db_path(path)  # the CLI's own path checks (an empty --db, a FIFO, :memory:)
    payload = optlib.train(
        path,
        env,
        task,
        options=names,
        retrieve=retrieve,
        top_p=top_p,
        base=base,
        mode=mode,
        base_reward=base_reward,
        offpolicy=offpolicy,
        relocate=relocate,
        steps=steps,
        seeds=seeds,
        seed_start=seed_start,
        workers=workers,
        executor=executor,
        out=out,
        resume=resume,
        preset=preset,
        overrides=parse_overrides(overrides),
        store=not no_store,
    )
    if as_json:
        emit_json(payload)
        return
    emit_table(
        payload["seeds"],
        [
            "seed",
            "run_id",
            "final_mean_reward",
            "steps_to_90pct",
            "eval_success_rate",
            "train_seconds",
        ],
    )
    png = payload["curve_png"]
    mean, std = payload["mean_final_reward"], payload["std_final_reward"]
    click.echo(
        (
            f"mean final reward {mean:.3f} +- {std:.3f}"
            if mean is not None
            else "mean final reward n/a (no episode finished)"
        )
        + (f"  (curves: {png})" if png else "")
    )


@click.command("train")
@click.option("--task", default="plank", show_default=True)
@click.option(
    "--steps",
    type=count(1, MAX_STEPS),
    default=20_000,
    show_default=True,
    help="Training steps per agent.",
)
@click.option("--no-sb3", is_flag=True, help="Skip Stable-Baselines3 even if installed.")
@click.option(
    "--repeats",
    type=count(1, MAX_REPEATS),
    default=3,
    show_default=True,
    help="Turns of the flat agents and SB3 (each reports its median).",
)
@json_option
def bench_train(task: str, steps: int, no_sb3: bool, repeats: int, as_json: bool) -> None:
    """Training env-steps/s on CraftWorld (10 envs): our flat A2C (base network alone; fused,
    and through autograd), SB3's A2C on the same env / network / rollout, taking turns, and our
    full hierarchical agent."""
    from optlib.adaptation.bench import bench_training

    out = bench_training(task=task, steps=steps, sb3=not no_sb3, repeats=repeats)
    if as_json:
        emit_json(out)
    else:
        emit_table(
            [{"agent": k, **v} for k, v in out["agents"].items()],
            ["agent", "steps_per_second", "seconds", "steps"],
        )
        for name, target in out["targets"].items():
            if out["ratios"][name] is not None:
                click.echo(f"{name} = {out['ratios'][name]:.2f}x (target >= {target:g}x)")
        click.echo(f"fused / autograd = {out['fused_vs_autograd']:.2f}x")
        click.echo(
            "hierarchical on the batched SMDP layer / on single envs (10 worlds) = "
            f"{out['smdp_batched_over_single']:.2f}x"
        )
        fl = out["optlib_hierarchical_op_floor"]
        target = fl.get("target_ms_per_rollout")
        click.echo(
            f"hierarchical per rollout: {fl['torch_calls_per_rollout']:.0f} torch calls x "
            f"{fl['us_per_cheapest_call']:.1f} us (the cheapest call) = a floor of "
            f"{fl['floor_ms_per_rollout']:.1f} ms"
            + (f"; the 5x target allows {target:.1f} ms" if target is not None else "")
        )
        ar = out["optlib_hierarchical_arithmetic_floor"]
        click.echo(
            f"hierarchical per rollout: {ar['macs_per_rollout'] / 1e6:.1f}M multiply-adds at this "
            f"core's best {ar['peak_macs_per_second'] / 1e9:.0f}G/s = a floor of "
            f"{ar['floor_ms_per_rollout']:.2f} ms"
            + (
                f" ({ar['floor_over_target']:.1f}x the 5x target's)"
                if "floor_over_target" in ar
                else ""
            )
            + f"; the flat agent's {ar['flat_macs_per_rollout'] / 1e6:.1f}M, "
            f"{ar['flat_floor_ms_per_rollout']:.2f} ms"
        )
        click.echo(
            f"hierarchical per rollout: its {ar['replay_products_per_rollout']:.0f} products "
            f"replayed back to back take {ar['replay_ms_per_rollout']:.2f} ms"
            + (
                f" ({ar['replay_over_target']:.1f}x the 5x target's)"
                if "replay_over_target" in ar
                else ""
            )
            + f"; the flat agent's {ar['flat_replay_ms_per_rollout']:.2f} ms"
            + (
                f" ({ar['flat_replay_over_target']:.1f}x the 8x target's)"
                if "flat_replay_over_target" in ar
                else ""
            )
        )
        ph, sq = out["optlib_flat_a2c_phases"], out["sqrt_on_zeros"]
        click.echo(
            f"flat A2C per rollout: collect {ph['collect_ms']:.2f} ms "
            f"(env {ph['env_ms']:.2f} ms, acting {ph['act_ms']:.2f} ms), "
            f"update {ph['update_ms']:.2f} ms"
            + (
                f" (env + acting + update {ph['components_ms']:.2f} ms: "
                f"{ph['components_over_target']:.1f}x the 8x target's "
                f"{ph['target_ms_per_rollout']:.2f} ms; the env's steps and the products "
                f"replayed alone {ph['env_and_products_over_target']:.1f}x)"
                if "components_over_target" in ph
                else ""
            )
            + "; input columns "
            f"touched: {ph['columns_per_rollout']:.0f} of {ph['input_columns']} per rollout, "
            f"{ph['columns_per_action']:.0f} per action"
        )
        click.echo(
            f"sqrt of {sq['values']} values: torch on zeros {sq['torch_sqrt_zeros_us']:.0f} us, "
            f"torch on random {sq['torch_sqrt_random_us']:.0f} us, "
            f"numpy on zeros {sq['numpy_sqrt_zeros_us']:.0f} us"
        )


def register(cli: click.Group) -> None:
    from optlib.cli.bench import bench

    cli.add_command(train_cmd)
    bench.add_command(bench_train)
