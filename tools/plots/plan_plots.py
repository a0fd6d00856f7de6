"""PNG of a planner result: obstacles, waypoints, search tree, plan, predicted envelope
(the thesis's Figures 3-30 and 3-35)."""

from __future__ import annotations

from pathlib import Path

from matplotlib.figure import Figure

from algorithms.plan_io import format_plan, format_probability
from algorithms.planner import PlanResult
from algorithms.scenario import Scenario
from tools.plots.plots import (
    TREE,
    WAYPOINT,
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
    finish_map(ax, f"{scenario.name} ({mode}): {format_plan(result.plan)}\n"
                   f"T = {result.duration:.1f} s, Phit = {format_probability(result.p_hit)}, "
                   f"{result.iterations} iterations, {result.wall_time_s:.2f} s")
    return save(fig, path)
