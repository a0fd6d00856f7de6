"""A flight log as a PNG: obstacles, goal, planned mean path with its one-sigma cross-track
envelope, and the track the vessel actually drove (matplotlib, no display)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from daemon.flight_log import FlightLog
from daemon.plan_envelope import envelope_edges


def plot_log(log: FlightLog, out: Path) -> None:
    """Draw the log's map, plans and track into ``out``."""
    fig, ax = plt.subplots(figsize=(9, 7))
    mission = log.last("mission")
    if mission is not None:
        for k, obstacle in enumerate(mission["obstacles"]):
            xy = np.array(obstacle["vertices"])
            ax.fill(xy[:, 0], xy[:, 1], color="0.6", zorder=1,
                    label="obstacle" if k == 0 else None)
        gx, gy = mission["goal"]
        ax.add_patch(plt.Circle((gx, gy), mission["goal_tolerance"], color="tab:green",
                                alpha=0.25))
        ax.plot(gx, gy, "s", color="tab:green", ms=8, label="goal")
    plans = [p for p in log.topics.get("plan", []) if len(p.get("mean_path", ())) > 1]
    for k, plan in enumerate(plans):
        path = np.array(plan["mean_path"])
        latest = k == len(plans) - 1
        ax.plot(path[:, 0], path[:, 1], "-", color="tab:blue", lw=1.5 if latest else 0.8,
                alpha=1.0 if latest else 0.4, zorder=3,
                label=f"planned {plan['plan']} (Phit {plan['p_hit']:.3f})" if latest else None)
        sigma = np.array(plan.get("cross_track_std", ()))
        if len(sigma) == len(path):
            left, right = envelope_edges(path, sigma)
            ax.fill(np.r_[left[:, 0], right[::-1, 0]], np.r_[left[:, 1], right[::-1, 1]],
                    color="tab:blue", alpha=0.15 if latest else 0.05, zorder=2,
                    label="predicted 1-sigma envelope" if latest else None)
    states = log.topics.get("state", [])
    if states:
        track = np.array([s["pose"][:2] for s in states])
        ax.plot(track[:, 0], track[:, 1], "-", color="tab:red", lw=1.2, zorder=4,
                label="actual track")
        ax.plot(*track[0], "o", color="tab:red", ms=5)
    meta = log.metadata.get("usv", {})
    ax.set_title(f"{log.path.name} ({meta.get('vehicle_id', '?')} {meta.get('kind', '')}, "
                 f"{log.span_s():.0f} s)")
    ax.set_aspect("equal")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
