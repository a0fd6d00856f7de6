"""Every PNG the CLI writes explains itself: each drawn element has a legend entry, the
legend covers no data, no map point sits on the axes' edge, and a flown mission's title
says how it ended. Read from the Figure each plot function returns."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from algorithms.error_stats import plan_controllers, predict
from algorithms.plan_io import read_plan_argument
from algorithms.planner import PlanningProblem, plan
from algorithms.scenario import load_scenario
from daemon.flight_log import FlightLog
from daemon.messages import MissionResult, PlanMessage
from sim.montecarlo import run_plan
from tools.commands.learn import fly_missions, plot_missions
from tools.commands.sitl import plot_mission
from tools.plots.flight_log_plot import plot_log
from tools.plots.plan_plots import plot_plan_result
from tools.plots.plots import plot_prediction
from tools.sitl import MissionSummary

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = load_scenario(ROOT / "scenarios" / "eccbaw.toml")


def legends(fig: Figure) -> list[set[str]]:
    """Each axes' legend labels, after checking that every line, collection and patch it
    draws is in its legend (by its label, or the gid of a group), that the legend does not
    overlap the axes, and that a map's points lie inside its limits."""
    FigureCanvasAgg(fig).draw()
    out = []
    for ax in fig.axes:
        legend = ax.get_legend()
        assert legend is not None, ax.get_title()
        labels = {t.get_text() for t in legend.get_texts()}
        for artist in [*ax.lines, *ax.collections, *ax.patches]:
            label = artist.get_label()
            name = artist.get_gid() if label.startswith("_") else label
            assert name in labels, (ax.get_title(), artist, name, labels)
        assert not legend.get_window_extent().overlaps(ax.get_window_extent()), labels
        if ax.get_aspect() == 1.0:  # a map
            (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
            for line in ax.lines:
                x, y = np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)
                x, y = x[np.isfinite(x)], y[np.isfinite(y)]  # a run's end is padded with NaN
                assert np.all((x0 < x) & (x < x1) & (y0 < y) & (y < y1)), line.get_label()
        out.append(labels)
    return out


def test_usv_mc_tells_the_runs_the_measured_and_the_predicted_envelope_apart(tmp_path):
    letter, items, start = read_plan_argument("eccbaw")
    p = SCENARIO.plan(letter, items, start)
    pred = predict(p, SCENARIO.vessel, dt=0.5)
    mc = run_plan(p, plan_controllers(SCENARIO.vessel, p), SCENARIO.vessel, runs=8,
                  samples=(pred.maneuver, pred.tau), seed=0)
    fig = plot_prediction(tmp_path / "mc.png", SCENARIO, p, pred, "mc", mc=mc)
    area, time_axes = legends(fig)
    assert {"Monte Carlo runs", "Monte Carlo mean", "Monte Carlo 1 sigma", "predicted mean",
            "predicted 1 sigma", "obstacles", "goal", "goal region (0.3 m)",
            "nominal plan"} <= area
    assert {"Monte Carlo sd", "predicted sd", "maneuver switches"} <= time_axes
    colours = {line.get_label(): line.get_color() for line in fig.axes[0].lines}
    assert colours["Monte Carlo runs"] != colours["Monte Carlo 1 sigma"]
    assert colours["Monte Carlo mean"] != colours["predicted mean"]


def test_usv_plan_explains_the_tree_the_waypoints_and_the_rings(tmp_path):
    result = plan(PlanningProblem.from_scenario(SCENARIO))
    (labels,) = legends(plot_plan_result(tmp_path / "plan.png", SCENARIO, result))
    assert {"search tree (branches tried)", "candidate waypoints (obstacle corners)",
            "waypoints the plan steers to", "obstacles", "predicted 1 sigma"} <= labels


def test_the_sitl_mission_plot_has_an_envelope_band_and_its_outcome_in_the_title(tmp_path):
    path = np.column_stack([np.linspace(0, 4.5, 30), np.linspace(0, -1, 30)])
    message = PlanMessage(0, "eccbaw", "{}", 38.8, 0.0172, 39.1,
                          mean_path=tuple(map(tuple, path)),
                          cross_track_std=tuple(np.linspace(0.0, 0.07, 30)))
    track = [(t, 0.15 * t, -0.03 * t, 0.0) for t in np.linspace(0, 30, 50)]
    summary = MissionSummary(4, message, MissionResult(0, 1, False, 0.6, 80.0,
                                                       reason="aborted: rc_lost"),
                             None, 0.7, track)
    fig = plot_mission(summary, SCENARIO, tmp_path / "mission4.png")
    (labels,) = legends(fig)
    assert {"obstacles", "goal region (0.3 m)", "goal", "start", "predicted 1 sigma",
            "planned mean path", "true track"} <= labels
    assert fig.axes[0].get_title().startswith(
        "mission 4: eccbaw, did NOT reach the goal (aborted: rc_lost)")


def test_usv_log_plot_keeps_its_legend_off_the_map(tmp_path):
    log = FlightLog(tmp_path / "x.mcap", metadata={"usv": {"kind": "mission"}})
    log.topics = {
        "mission": [{"goal": [4.5, -1.0], "goal_tolerance": 0.3, "_log_time_ns": 0,
                     "obstacles": [{"vertices": [[1.6, -1.1], [3.2, -1.1], [3.2, 1.0]]}]}],
        "plan": [{"plan": p, "p_hit": 0.01, "_log_time_ns": 1, "mean_path": [[0, 0], [4, -1]],
                  "cross_track_std": [0.0, 0.05]} for p in ("ew", "eccbaw")],
        "state": [{"pose": [0.1 * k, -0.02 * k, 0.0], "_log_time_ns": 2 + k}
                  for k in range(40)],
        "mission_result": [{"reached": True, "reason": "plan complete",
                            "distance_to_goal": 0.1, "duration": 40.0, "_log_time_ns": 50}],
    }
    fig = plot_log(log, tmp_path / "log.png")
    (labels,) = legends(fig)
    assert {"obstacles", "goal", "earlier plans", "predicted 1 sigma",
            "planned eccbaw (Phit 1.0%)", "estimated track (state)"} <= labels
    assert "goal reached" in fig.axes[0].get_title()


def test_usv_learn_labels_the_estimate_its_band_and_the_truth(tmp_path):
    letter, items, start = read_plan_argument("eccbaw")
    records = list(fly_missions(SCENARIO, letter, items, start, SCENARIO.vessel.beta,
                                {"b3": 0.05}, missions=1))
    (labels,) = legends(plot_missions(records, tmp_path / "learn.png"))
    assert labels == {"estimate", "estimate +- 1 sd", "truth", "mission start"}


def test_usv_predict_learn_labels_both_predictions_and_the_maneuver_ends(tmp_path):
    from tools.commands.predict import plan_convergence
    from tools.plots.convergence_plots import plot_convergence

    letter, items, start = read_plan_argument("eccbaw")
    plan_ = SCENARIO.plan(letter, items, start)
    conv = plan_convergence(SCENARIO, plan_, "a11=0.1,b3=0.04", 1.0, 0.1)
    panels = legends(plot_convergence(tmp_path / "conv.png", conv, "eccbaw"))
    assert panels == [{"correlated prediction", "inverse Wishart", "maneuver end"}] * 2
