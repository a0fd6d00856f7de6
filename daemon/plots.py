"""PNG plots of plans, predicted error envelopes and Monte Carlo runs (matplotlib, no display)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from algorithms.error_stats import CROSS, ErrorPrediction
from algorithms.maneuvers import Plan
from algorithms.scenario import Scenario
from sim.montecarlo import MonteCarloResult


def _envelope(pose: np.ndarray, ref_heading: np.ndarray, sigma: np.ndarray) -> tuple:
    """Left and right edges of pose +- sigma across the reference heading."""
    nx, ny = -np.sin(ref_heading), np.cos(ref_heading)
    left = np.stack([pose[:, 0] + sigma * nx, pose[:, 1] + sigma * ny], axis=-1)
    right = np.stack([pose[:, 0] - sigma * nx, pose[:, 1] - sigma * ny], axis=-1)
    return left, right


def _map(ax: plt.Axes, scenario: Scenario, plan: Plan) -> None:
    for poly in scenario.obstacles:
        x, y = poly.exterior.xy
        ax.fill(x, y, color="0.6", zorder=1)
    gx, gy = scenario.goal
    ax.add_patch(plt.Circle((gx, gy), scenario.goal_tolerance, color="tab:green", alpha=0.25))
    ax.plot(gx, gy, "s", color="tab:green", ms=8, label="goal")
    t = np.linspace(0.0, plan.duration, max(200, int(plan.duration * 10)))
    _, ref, _ = plan.reference(t)
    ax.plot(ref[:, 0], ref[:, 1], "k-", lw=1.5, label="nominal plan", zorder=3)
    ends = np.array([plan.start] + [m.end for m in plan.maneuvers])
    ax.plot(ends[:, 0], ends[:, 1], "k.", ms=6, zorder=3)
    for m in plan.maneuvers:
        if m.waypoint is not None:
            ax.plot(*m.waypoint, "o", mfc="none", mec="k", ms=12)
    ax.set_aspect("equal")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.grid(alpha=0.3)


def plot_prediction(
    path: Path,
    scenario: Scenario,
    plan: Plan,
    pred: ErrorPrediction,
    title: str,
    mc: MonteCarloResult | None = None,
) -> None:
    """Map with the nominal plan, predicted mean path and one-sigma cross-track envelope
    (and Monte Carlo trajectories, mean and envelope if given); below, the cross-track
    mean and standard deviation against time."""
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(9, 10), gridspec_kw={"height_ratios": [3, 1.3]})
    _map(ax, scenario, plan)
    heading = pred.ref_pose[:, 2]
    sd = pred.std(CROSS)
    if mc is not None:
        for tr in mc.trajectories:
            ax.plot(tr[:, 0], tr[:, 1], color="tab:red", lw=0.4, alpha=0.35, zorder=2)
        mc_pose = np.nanmean(mc.pose, axis=0)
        ax.plot(mc_pose[:, 0], mc_pose[:, 1], color="tab:red", lw=1.5, label="Monte Carlo mean")
        left, right = _envelope(mc_pose, heading, mc.std()[:, CROSS])
        ax.plot(left[:, 0], left[:, 1], color="tab:red", lw=0.8)
        ax.plot(right[:, 0], right[:, 1], color="tab:red", lw=0.8, label="Monte Carlo 1 sigma")
    mean = pred.mean_pose
    ax.plot(mean[:, 0], mean[:, 1], "--", color="tab:blue", lw=1.5, label="predicted mean")
    left, right = _envelope(mean, heading, sd)
    ax.fill(
        np.concatenate([left[:, 0], right[::-1, 0]]),
        np.concatenate([left[:, 1], right[::-1, 1]]),
        color="tab:blue",
        alpha=0.2,
        label="predicted 1 sigma",
        zorder=2,
    )
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    ax2.plot(pred.t, sd, "--", color="tab:blue", label="predicted sd")
    ax2.plot(pred.t, pred.mean[:, CROSS], ":", color="tab:blue", label="predicted mean")
    if mc is not None:
        ax2.plot(pred.t, mc.std()[:, CROSS], color="tab:red", lw=1, label="Monte Carlo sd")
        ax2.plot(pred.t, mc.mean()[:, CROSS], color="tab:red", lw=0.8, alpha=0.7,
                 label="Monte Carlo mean")
    for t0 in plan.starts[1:]:
        ax2.axvline(t0, color="0.8", lw=0.8)
    ax2.set_xlabel("plan time (s)")
    ax2.set_ylabel("cross-track error (m)")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
