"""PNG of a planner result: obstacles, waypoints, search tree, plan, predicted envelope
(the thesis's Figures 3-30 and 3-35)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from algorithms.error_stats import CROSS
from algorithms.plan_io import format_plan
from algorithms.planner import PlanResult
from algorithms.scenario import Scenario
from daemon.plots import _envelope, _map


def plot_plan_result(path: Path, scenario: Scenario, result: PlanResult) -> None:
    """Map with the search tree (grey), the waypoints (pink circles), the chosen plan
    (black), the predicted mean path (blue dashed) and its one-sigma cross-track envelope."""
    fig, ax = plt.subplots(figsize=(9, 7))
    for branch in result.tree:
        ax.plot(branch[:, 0], branch[:, 1], color="tab:purple", lw=0.4, alpha=0.35, zorder=1)
    if len(result.waypoints):
        ax.plot(result.waypoints[:, 0], result.waypoints[:, 1], "o", ms=9, mfc="none",
                mec="tab:pink", mew=1.5, label="waypoints", zorder=2)
    _map(ax, scenario, result.plan)
    pred = result.prediction
    mean = pred.mean_pose
    ax.plot(mean[:, 0], mean[:, 1], "--", color="tab:blue", lw=1.5, label="predicted mean")
    left, right = _envelope(mean, pred.ref_pose[:, 2], pred.std(CROSS))
    ax.fill(np.concatenate([left[:, 0], right[::-1, 0]]),
            np.concatenate([left[:, 1], right[::-1, 1]]),
            color="tab:blue", alpha=0.2, label="predicted 1 sigma", zorder=2)
    mode = "time-only" if result.time_only else "robust"
    ax.set_title(f"{scenario.name} ({mode}): {format_plan(result.plan)}\n"
                 f"T = {result.duration:.1f} s, Phit = {result.p_hit:.1%}, "
                 f"{result.iterations} iterations, {result.wall_time_s:.2f} s", fontsize=9)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
