"""Figures for the docs: an episode of the planner's sequence, frame by frame."""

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
