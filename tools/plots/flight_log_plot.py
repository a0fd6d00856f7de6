"""A flight log as a PNG: obstacles, goal, planned mean path with its one-sigma cross-track
envelope, and the track the vessel actually drove (``tools.plots.plots.plot_flown_mission``,
the figure `usv sitl` draws of each mission)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from algorithms.plan_io import format_probability
from daemon.flight_log import FlightLog, outcome
from tools.plots.plots import plot_flown_mission


def plot_log(log: FlightLog, out: Path) -> Figure:
    """Draw the log's map, plans and track into ``out``; the Figure."""
    mission = log.last("mission")
    obstacles = [np.array(o["vertices"]) for o in mission["obstacles"]] if mission else []
    goal, tolerance = (mission["goal"], mission["goal_tolerance"]) if mission else (None, 0)
    plans = [p for p in log.topics.get("plan", []) if len(p.get("mean_path", ())) > 1]
    latest = plans[-1] if plans else None
    states = log.topics.get("state", [])
    track = np.array([s["pose"][:2] for s in states]) if states else np.zeros((0, 2))
    meta = log.metadata.get("usv", {})
    kind = meta.get("kind", "")
    title = (f"{log.path.name} ({meta.get('vehicle_id', '?')} {kind}, {log.span_s():.0f} s "
             "of vehicle time)" + (f"\n{outcome(log)}" if kind == "mission" else ""))
    return plot_flown_mission(
        out, obstacles, goal, tolerance,
        np.array(latest["mean_path"]) if latest else np.zeros((0, 2)),
        np.array(latest.get("cross_track_std", ())) if latest else np.zeros(0),
        track, title, start=track[0] if len(track) else None,
        earlier_plans=[np.array(p["mean_path"]) for p in plans[:-1]],
        plan_label=(f"planned {latest['plan']} (Phit {format_probability(latest['p_hit'])})"
                    if latest else "planned mean path"),
        track_label="estimated track (state)")
