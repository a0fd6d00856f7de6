"""PNG plots of plans, predicted error envelopes, Monte Carlo runs and flown missions
(matplotlib's object API on the Agg canvas: no display, no pyplot state, safe off the
main thread).

Every drawn element has a legend entry: an element drawn many times (Monte Carlo runs,
the search tree's branches) carries one label on its first member and the same label as
the ``gid`` of the others. The legend sits outside the axes, and the map's limits are
padded, so neither hides data. Each plot function returns its Figure (already saved).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from algorithms.error_stats import CROSS, ErrorPrediction
from algorithms.maneuvers import Plan
from algorithms.scenario import Scenario
from daemon.errors import UserError
from daemon.plan_envelope import envelope_edges, path_envelope
from sim.montecarlo import MonteCarloResult

OBSTACLE = "0.6"
GOAL = "tab:green"
PLAN = "black"
PREDICTED = "tab:blue"
MEASURED = "tab:orange"
RUNS = "0.45"
TRACK = "tab:red"
TREE = "tab:purple"
WAYPOINT = "tab:pink"
MAP_PADDING = 0.08
"""Share of the data's extent added around a map, so nothing sits on its edge."""


def draw_band(ax: Axes, left: np.ndarray, right: np.ndarray, label: str | None,
              color: str = PREDICTED, alpha: float = 0.2) -> None:
    """The area between two edges (a one-sigma envelope)."""
    ax.fill(np.concatenate([left[:, 0], right[::-1, 0]]),
            np.concatenate([left[:, 1], right[::-1, 1]]),
            color=color, alpha=alpha, lw=0, label=label, zorder=2)


def draw_group(ax: Axes, paths: Sequence[np.ndarray], label: str, **style) -> None:
    """Many paths as one legend entry (``label`` on the first, as ``gid`` on the rest)."""
    for k, xy in enumerate(paths):
        (line,) = ax.plot(xy[:, 0], xy[:, 1], label=label if k == 0 else None, **style)
        line.set_gid(label)


def draw_area(ax: Axes, obstacles: Sequence[np.ndarray], goal: Sequence[float] | None,
              tolerance: float, start: np.ndarray | None = None) -> None:
    """The obstacles, the goal with its tolerance circle (if known), and the start (if
    given)."""
    for k, xy in enumerate(obstacles):
        (patch,) = ax.fill(xy[:, 0], xy[:, 1], color=OBSTACLE, zorder=1,
                           label="obstacles" if k == 0 else None)
        patch.set_gid("obstacles")
    if goal is not None:
        ax.add_patch(Circle(tuple(goal), tolerance, color=GOAL, alpha=0.25, lw=0, zorder=1,
                            label=f"goal region ({tolerance:g} m)"))
        ax.plot(*goal, "s", color=GOAL, ms=7, zorder=5, label="goal")
    if start is not None:
        ax.plot(start[0], start[1], "o", color=PLAN, mfc="white", ms=7, zorder=5,
                label="start")


def finish_map(ax: Axes, title: str) -> None:
    """Equal axes padded around the data, a grid, the title, the legend outside."""
    ax.set_aspect("equal")
    ax.margins(MAP_PADDING)
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.grid(alpha=0.3)
    ax.set_title(title, fontsize=10)
    outside_legend(ax)


def outside_legend(ax: Axes) -> None:
    """The axes' legend to the right of it, where it covers no data."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, borderaxespad=0.0)


def save(fig: Figure, path: Path) -> Figure:
    """Write the figure as a PNG (parent directory created); the figure. UserError naming
    the file if it cannot be written."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=110, bbox_inches="tight")
    except OSError as exc:
        raise UserError(f"cannot write {path}: {exc.strerror}") from None
    return fig


def draw_plan(ax: Axes, scenario: Scenario, plan: Plan) -> None:
    """The scenario's area and the nominal plan: its path, the maneuver switches and the
    waypoints it steers to."""
    draw_area(ax, [np.asarray(p.exterior.coords) for p in scenario.obstacles],
              scenario.goal, scenario.goal_tolerance, np.asarray(plan.start)[:2])
    t = np.linspace(0.0, plan.duration, max(200, int(plan.duration * 10)))
    _, ref, _ = plan.reference(t)
    ax.plot(ref[:, 0], ref[:, 1], "-", color=PLAN, lw=1.2, label="nominal plan", zorder=3)
    ends = np.array([m.end for m in plan.maneuvers[:-1]])
    if len(ends):
        ax.plot(ends[:, 0], ends[:, 1], ".", color=PLAN, ms=6, zorder=3,
                label="maneuver switches")
    waypoints = np.array([m.waypoint for m in plan.maneuvers if m.waypoint is not None])
    if len(waypoints):
        ax.plot(waypoints[:, 0], waypoints[:, 1], "o", mfc="none", mec=PLAN, ms=12, zorder=4,
                label="waypoints the plan steers to")


def draw_prediction(ax: Axes, pred: ErrorPrediction) -> None:
    """The predicted mean path and its one-sigma cross-track envelope (Algorithm 5)."""
    mean = pred.mean_pose
    left, right = envelope_edges(mean, pred.ref_pose[:, 2], pred.std(CROSS))
    draw_band(ax, left, right, "predicted 1 sigma")
    ax.plot(mean[:, 0], mean[:, 1], "--", color=PREDICTED, lw=1.5, zorder=6,
            label="predicted mean")


def plot_prediction(
    path: Path,
    scenario: Scenario,
    plan: Plan,
    pred: ErrorPrediction,
    title: str,
    mc: MonteCarloResult | None = None,
) -> Figure:
    """Map with the nominal plan, predicted mean path and one-sigma cross-track envelope
    (and Monte Carlo trajectories, mean and envelope if given); below, the cross-track
    mean and standard deviation against time."""
    fig = Figure(figsize=(10, 10))
    ax, ax2 = fig.subplots(2, 1, gridspec_kw={"height_ratios": [3, 1.3]})
    draw_plan(ax, scenario, plan)
    if mc is not None:
        draw_group(ax, list(mc.trajectories), "Monte Carlo runs", color=RUNS, lw=0.4,
                   alpha=0.3, zorder=1.5)
        mc_pose = np.nanmean(mc.pose, axis=0)
        left, right = envelope_edges(mc_pose, pred.ref_pose[:, 2], mc.std()[:, CROSS])
        draw_group(ax, [left, right], "Monte Carlo 1 sigma", color=MEASURED, lw=1.0, ls=":",
                   zorder=5)
        ax.plot(mc_pose[:, 0], mc_pose[:, 1], "-", color=MEASURED, lw=3.0, alpha=0.8,
                zorder=4, label="Monte Carlo mean")
    draw_prediction(ax, pred)
    finish_map(ax, title)
    sd = pred.std(CROSS)
    if mc is not None:
        ax2.plot(pred.t, mc.std()[:, CROSS], "-", color=MEASURED, lw=3.0, alpha=0.8,
                 label="Monte Carlo sd")
        ax2.plot(pred.t, mc.mean()[:, CROSS], ":", color=MEASURED, lw=2.0,
                 label="Monte Carlo mean")
    ax2.plot(pred.t, sd, "--", color=PREDICTED, lw=1.5, label="predicted sd")
    ax2.plot(pred.t, pred.mean[:, CROSS], "-.", color=PREDICTED, lw=1.2,
             label="predicted mean")
    for k, t0 in enumerate(plan.starts[1:]):
        line = ax2.axvline(t0, color="0.8", lw=0.8, zorder=0,
                           label="maneuver switches" if k == 0 else None)
        line.set_gid("maneuver switches")
    ax2.set_xlabel("plan time (s)")
    ax2.set_ylabel("cross-track error (m)")
    ax2.grid(alpha=0.3)
    outside_legend(ax2)
    return save(fig, path)


def plot_flown_mission(path: Path, obstacles: Sequence[np.ndarray],
                       goal: Sequence[float] | None,
                       tolerance: float, mean_path: np.ndarray, cross_track_std: np.ndarray,
                       track: np.ndarray, title: str, *, start: np.ndarray | None = None,
                       earlier_plans: Sequence[np.ndarray] = (),
                       plan_label: str = "planned mean path",
                       track_label: str = "true track") -> Figure:
    """A flown mission (``usv sitl``, ``usv log plot``): the area, the planned mean path
    with its one-sigma cross-track envelope (as ``usv predict`` draws it), plans replaced
    before it (faint) and the track the vessel drove."""
    fig = Figure(figsize=(9, 6))
    ax = fig.subplots()
    draw_area(ax, obstacles, goal, tolerance, start)
    if len(earlier_plans):
        draw_group(ax, list(earlier_plans), "earlier plans", color=PREDICTED, lw=0.8,
                   alpha=0.4, zorder=3)
    if len(mean_path) > 1:
        if len(cross_track_std) == len(mean_path):
            left, right = path_envelope(mean_path, cross_track_std)
            draw_band(ax, left, right, "predicted 1 sigma")
        ax.plot(mean_path[:, 0], mean_path[:, 1], "--", color=PREDICTED, lw=1.5, zorder=3,
                label=plan_label)
    if len(track):
        ax.plot(track[:, 0], track[:, 1], "-", color=TRACK, lw=1.2, zorder=4,
                label=track_label)
    finish_map(ax, title)
    return save(fig, path)
