"""``adaptation.runner``'s curves: mean and spread over seeds, reference levels as lines, one
panel per task (the Kitchen's Figure 13)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pytest

from optlib.adaptation.runner import LEVEL_STYLES, draw_curves, plot_panels
from optlib.adaptation.trainer import TrainResult


def _result(values: list[float]) -> TrainResult:
    curve = [{"step": 100.0 * (i + 1), "success_rate": v} for i, v in enumerate(values)]
    return TrainResult(config={}, metrics={}, curve=curve)


def test_draw_curves_is_the_seeds_mean_with_each_level_a_line():
    fig, ax = plt.subplots()
    groups = {"ADAPT": [_result([0.0, 0.5, 1.0]), _result([0.2, 0.7, 0.8])]}
    levels = {"ADAPT": {"optimum": 1.0, "random": 0.05, "thesis": None}}
    draw_curves(ax, groups, "success_rate", levels)
    mean = ax.lines[0]
    np.testing.assert_allclose(mean.get_ydata(), [0.1, 0.6, 0.9])
    drawn = {line.get_linestyle(): line.get_ydata()[0] for line in ax.lines[2:]}
    styles = dict(LEVEL_STYLES)
    assert drawn == {styles["optimum"]: 1.0, styles["random"]: 0.05}
    assert len(ax.lines) == 4  # mean, its faint all-windows twin, two levels (no thesis line)
    # the spread is the seeds' min-max band
    band = ax.collections[0].get_paths()[0].vertices[:, 1]
    assert band.min() == pytest.approx(0.0) and band.max() == pytest.approx(1.0)
    plt.close(fig)


def test_plot_panels_writes_one_column_per_task(tmp_path):
    runs = {"HRL-N": [_result([1.0, 1.0])], "HRL-ADAPT_N-1": [_result([0.1, 0.9])]}
    levels = {"task-a": {"success_rate": {"HRL-N": {"optimum": 1.0, "random": 0.1}}}}
    png = plot_panels(
        {"task-a": runs, "task-b": runs},
        tmp_path / "k.png",
        keys=("success_rate",),
        levels=levels,
        title="t",
    )
    img = plt.imread(png)
    assert img.shape[1] > img.shape[0]  # two panels side by side


def test_windows_of_too_few_episodes_are_faint_not_counted():
    # the first window holds 3 short, lucky episodes: a success rate of 1 no policy earned
    curve = [
        {"step": 100.0, "success_rate": 1.0, "episodes": 3},
        {"step": 200.0, "success_rate": 0.2, "episodes": 40},
        {"step": 300.0, "success_rate": 0.6, "episodes": 45},
    ]
    fig, ax = plt.subplots()
    draw_curves(ax, {"Full": [TrainResult(config={}, metrics={}, curve=curve)]}, "success_rate")
    counted, every = (np.asarray(line.get_ydata(), dtype=float) for line in ax.lines[:2])
    assert np.isnan(counted[0]) and counted[1:].tolist() == [0.2, 0.6]
    assert every.tolist() == [1.0, 0.2, 0.6]  # the faint line under it shows them all
    assert ax.lines[1].get_alpha() < 1 and ax.lines[0].get_alpha() is None  # faint under solid
    plt.close(fig)
