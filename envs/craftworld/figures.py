"""Figures and tables for the docs: an episode of the planner's sequence, frame by frame, and
what the planner's sequences score."""

from __future__ import annotations

from pathlib import Path


def episode_figure(task: str, seed: int, path: str | Path) -> Path:
    """Save the start world and the world after each option of the planner's first sequence."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    from optlib.envs.craftworld import api
    from optlib.envs.craftworld.env import palette, render_rgb

    env = api.make_env(task)
    env.reset(seed=seed)
    book = env.book
    frames, titles = [render_rgb(env.state)], [f"start (seed {seed})"]
    for name in api.plan(task, env.state)[0]:
        env.teleport(api.make_option(name))
        frames.append(render_rgb(env.state))
        titles.append(f"after {name} (t={env.state.t})")
    colours = palette(book)
    fig, axes = plt.subplots(1, len(frames), figsize=(3.2 * len(frames), 4.2))
    for ax, frame, title in zip(axes, frames, titles, strict=True):
        ax.imshow(frame)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    kinds = [k for k in book.environment + book.primitives if k != book.boundary]
    handles = [Patch(color=colours[k + 1] / 255, label=book.kinds[k]) for k in kinds]
    fig.legend(handles=handles, loc="lower center", ncol=9, fontsize=8, frameon=False)
    fig.suptitle(
        f"CraftWorld {task!r}: the planner's sequence in teleport mode "
        "(white: agent, red tick: facing)",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    path = Path(path)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def plan_returns(task: str, episodes: int = 100, seed: int = 0) -> dict:
    """What the planner's sequences score in teleport mode over ``episodes`` worlds (seeds
    ``seed .. seed + episodes - 1``), the reference point for the thesis's Table 2: the mean
    R_av (the thesis's accounting: each decision's reward discounted over its own length) and length of its first sequence, and the mean of the best return
    among all its sequences in each world (the ceiling for an agent given those options)."""
    import numpy as np

    from optlib.core.errors import InvalidInputError
    from optlib.envs.craftworld import api
    from optlib.envs.smdp import SMDPEnv

    if episodes < 1:
        raise InvalidInputError(f"episodes must be positive, got {episodes}")
    names = api.option_names()
    env = api.make_env(task)
    smdp = SMDPEnv(env, [api.make_option(n) for n in names], mode="teleport", base=False)

    def play(seq: list[str]) -> tuple[float, int, bool]:
        total, terminated = 0.0, False
        for name in seq:
            _, r, terminated, truncated, _ = smdp.step(names.index(name))
            total += r  # R_av: each decision's reward discounted over its own length
            if terminated or truncated:
                break
        return total, env.state.t, bool(terminated)

    first, best, steps, solved = [], [], [], 0
    for s in range(seed, seed + episodes):
        smdp.reset(seed=s)
        start = env.snapshot()
        plans = api.plan(task, env.state)
        results = []
        for seq in plans:
            env.restore(start)
            results.append(play(seq))
        first.append(results[0][0])
        steps.append(results[0][1])
        solved += results[0][2]
        best.append(max(r[0] for r in results))
    return {
        "task": task,
        "episodes": episodes,
        "mean_return": round(float(np.mean(first)), 4),
        "best_return": round(float(np.mean(best)), 4),
        "mean_steps": round(float(np.mean(steps)), 2),
        "solved": solved,
    }
