"""PNG plots of the 2D grid example (thesis 5.2): a map with its plan, and the practicing map.

Like Figures 5-4 and 5-6: walls, start, goal, the plan with one standard deviation of
predicted position error at every step, and sample Monte Carlo flights; and like Figure
5-7: where in (P0, W) the condition (5.26) and the planner choose to practice.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Ellipse, Patch, Rectangle

from algorithms.grid2d.flight import FlightResult
from algorithms.grid2d.grid_map import GridMap
from algorithms.grid2d.prediction import PlanPrediction
from tools.plots.plots import save

SAMPLE_FLIGHTS = 10


def plot_grid_plan(path: Path, grid: GridMap, pred: PlanPrediction, title: str,
                   flights: FlightResult | None = None) -> Figure:
    """The map, the plan with its 1-sd error ellipses, and up to 10 flown runs; the Figure."""
    fig = Figure(figsize=(7.5, 6.5))
    ax = fig.subplots()
    handles = []
    for x0, x1, y0, y1 in grid.walls:
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="0.55", zorder=1))
    handles.append(Patch(color="0.55", label="wall"))
    free = np.argwhere(grid.free) + np.array([grid.x_cells[0], grid.y_cells[0]])
    ax.plot(free[:, 0], free[:, 1], ".", color="0.75", ms=3, zorder=2)
    handles.append(Line2D([], [], ls="", marker=".", color="0.75", label="free cell"))
    cells, sd = pred.cells, np.sqrt(pred.error_variance)
    for (x, y), (sx, sy) in zip(cells[1:], sd[1:], strict=True):
        ax.add_patch(Ellipse((x, y), 2 * sx, 2 * sy, fill=False, ec="tab:blue", lw=1, zorder=3))
    handles.append(Patch(fill=False, ec="tab:blue", label="predicted position error, 1 sd"))
    if flights is not None:
        for run in range(min(SAMPLE_FLIGHTS, flights.runs)):
            color = "tab:red" if flights.hit[run] else "tab:green"
            ax.plot(*flights.positions[run].T, ":", color=color, lw=1, zorder=4)
        handles += [Line2D([], [], ls=":", color="tab:green", label="Monte Carlo run, clear"),
                    Line2D([], [], ls=":", color="tab:red", label="Monte Carlo run, hit a wall")]
    ax.plot(cells[:, 0], cells[:, 1], "k-", marker="o", ms=3, lw=1.5, zorder=5)
    handles.append(Line2D([], [], color="k", marker="o", ms=3, label=f"plan {pred.plan}"))
    robot = Circle(grid.start, grid.robot_radius, color="tab:red", alpha=0.8, zorder=6)
    ax.add_patch(robot)
    handles.append(Line2D([], [], ls="", marker="o", ms=10, color="tab:red", alpha=0.8,
                          label=f"robot at the start (radius {grid.robot_radius:g} m)"))
    ax.plot(*grid.goal, "s", color="tab:red", ms=11, mfc="none", mew=2, zorder=6)
    handles.append(Line2D([], [], ls="", marker="s", ms=11, color="tab:red", mfc="none", mew=2,
                          label="goal"))
    ax.set_xlim(grid.x_cells[0] - 1.5, grid.x_cells[1] + 1.5)
    ax.set_ylim(grid.y_cells[0] - 1.5, grid.y_cells[1] + 1.5)
    ax.set_aspect("equal")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    return _finish(fig, ax, title, handles, path)


def plot_practicing_map(path: Path, P0: np.ndarray, W: np.ndarray, condition: np.ndarray,
                        planner: np.ndarray, example: tuple[float, float], title: str) -> Figure:
    """Where (5.26) (``condition``) and the planner (``planner``), both [i_P0, i_W] booleans,
    choose the practicing plan; ``example`` marks one (P0, W) point; the Figure."""
    classes = condition.astype(int) + 2 * planner.astype(int)
    colors = ["0.2", "tab:orange", "tab:purple", "white"]
    labels = ["neither practices (the shortest plan)", "(5.26) practices, the planner does not",
              "the planner practices, (5.26) does not", "both practice"]
    fig = Figure(figsize=(7.5, 5.5))
    ax = fig.subplots()
    ax.pcolormesh(W, P0, classes, cmap=ListedColormap(colors), vmin=-0.5, vmax=3.5,
                  shading="nearest", edgecolors="0.85", linewidth=0.2)
    handles = [Patch(fc=c, ec="0.5", label=f"{lab}: {int(np.sum(classes == k))} points")
               for k, (c, lab) in enumerate(zip(colors, labels, strict=True))]
    ax.plot(example[1], example[0], "*", color="tab:red", ms=14, mec="k")
    handles.append(Line2D([], [], ls="", marker="*", color="tab:red", mec="k", ms=14,
                          label=f"the thesis's example P0 = {example[0]:g}, W = {example[1]:g}"))
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("W, measurement noise variance")
    ax.set_ylabel("P0, prior gain variance")
    return _finish(fig, ax, title, handles, path)


def _finish(fig: Figure, ax: Axes, title: str, handles: list, path: Path) -> Figure:
    """Title, the legend (one entry per drawn element) beside the axes, and the PNG."""
    ax.set_title(title, fontsize=10)
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return save(fig, path)
