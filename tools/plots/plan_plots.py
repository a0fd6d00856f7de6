"""PNG of a planner result: obstacles, waypoints, search tree, plan, predicted envelope
(the thesis's Figures 3-30 and 3-35), and with model uncertainty the spread of the quadrature
points' mean paths (Figure 5-16)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from algorithms.model_uncertainty import PlanRisk
from algorithms.plan_io import format_plan, format_probability
from algorithms.planner import PlanResult
from algorithms.scenario import Scenario
from tools.plots.plots import (
    TRACK,
    TREE,
    WAYPOINT,
    draw_band,
    draw_group,
    draw_plan,
    draw_prediction,
    finish_map,
    save,
)


def plot_plan_result(path: Path, scenario: Scenario, result: PlanResult) -> Figure:
    """Map with the search tree, the candidate waypoints, the chosen plan with the
    waypoints it steers to, the predicted mean path and its one-sigma cross-track
    envelope; the Figure."""
    fig = Figure(figsize=(10, 7))
    ax = fig.subplots()
    draw_group(ax, list(result.tree), "search tree (branches tried)", color=TREE, lw=0.4,
               alpha=0.35, zorder=1)
    if len(result.waypoints):
        ax.plot(result.waypoints[:, 0], result.waypoints[:, 1], "o", ms=9, mfc="none",
                mec=WAYPOINT, mew=1.5, label="candidate waypoints (obstacle corners)",
                zorder=2)
    draw_plan(ax, scenario, result.plan)
    draw_prediction(ax, result.prediction)
    mode = "time-only" if result.time_only else "robust"
    known = ""
    if result.risk is not None:
        draw_point_spread(ax, result.risk)
        mode = "integrated, " + ", ".join(f"{n} sd {result.risk.parameter_sd[0, i]:g}"
                                          for i, n in enumerate(result.risk.names))
        known = f" ({format_probability(result.phit_known)} were the model known)"
    finish_map(ax, f"{scenario.name} ({mode}): {format_plan(result.plan)}\n"
                   f"T = {result.duration:.1f} s, Phit = {format_probability(result.p_hit)}"
                   f"{known}, {result.iterations} iterations, {result.wall_time_s:.2f} s")
    return save(fig, path)


def draw_point_spread(ax: Axes, risk: PlanRisk) -> None:
    """Each quadrature point's predicted mean path (line width by weight) and the band their
    cross-track offsets from the reference span."""
    ref, pose = risk.ref_pose, risk.mean_pose
    normal = np.stack([-np.sin(ref[:, 2]), np.cos(ref[:, 2])], axis=-1)
    offset = np.einsum("nsk,sk->ns", pose[:, :, :2] - ref[None, :, :2], normal)
    lo, hi = offset.min(axis=0), offset.max(axis=0)
    draw_band(ax, ref[:, :2] + hi[:, None] * normal, ref[:, :2] + lo[:, None] * normal,
              "spread of the quadrature points' mean paths", color=TRACK, alpha=0.18)
    widths = 0.4 + 2.0 * risk.weights / risk.weights.max()
    for j, xy in enumerate(pose):
        ax.plot(xy[:, 0], xy[:, 1], "-", color=TRACK, lw=widths[j], alpha=0.6, zorder=5,
                label="quadrature points' mean paths" if j == 0 else None)
