"""`usv predict`: the predicted mean path and error envelope of a plan (Algorithm 5), and
how much of it the scenario's actuator cannot give (``algorithms.saturation``)."""

from __future__ import annotations

import argparse

from algorithms.error_stats import (
    ALONG,
    CROSS,
    HEADING,
    ErrorPrediction,
    plan_controllers,
    predict,
)
from algorithms.maneuvers import Plan
from algorithms.plan_io import format_plan, plan_to_json
from algorithms.saturation import predicted_saturation
from daemon.commands._shared import add_scenario_and_plan, load_scenario_and_plan, write_json


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `predict` subcommand."""
    p = sub.add_parser("predict", help="predict a plan's mean path and error envelope")
    add_scenario_and_plan(p)
    p.add_argument("--dt", type=float, default=0.5, help="sample interval in seconds")
    p.set_defaults(func=run)


def prediction_json(pred: ErrorPrediction) -> dict:
    """The prediction's samples as JSON-ready lists."""
    return {
        "t": pred.t.tolist(),
        "maneuver": pred.maneuver.tolist(),
        "ref_pose": pred.ref_pose.tolist(),
        "mean_pose": pred.mean_pose.tolist(),
        "mean_e0": pred.mean.tolist(),
        "std_along": pred.std(ALONG).tolist(),
        "std_cross": pred.std(CROSS).tolist(),
        "std_heading": pred.std(HEADING).tolist(),
    }


def summary(plan: Plan, pred: ErrorPrediction) -> str:
    """One paragraph a person reads: the plan and its largest predicted errors."""
    return (
        f"plan {format_plan(plan)}: {len(plan.maneuvers)} maneuvers, {plan.duration:.1f} s\n"
        f"max cross-track sd {pred.std(CROSS).max():.3f} m, "
        f"max heading sd {pred.std(HEADING).max():.3f} rad, "
        f"end cross-track mean {pred.mean[-1, CROSS]:+.3f} m"
    )


def run(args: argparse.Namespace) -> int:
    """Predict, print a summary, write the PNG and JSON asked for."""
    scenario, plan = load_scenario_and_plan(args)
    controllers = plan_controllers(scenario.vessel, plan)
    pred = predict(plan, scenario.vessel, dt=args.dt, controllers=controllers)
    print(summary(plan, pred))
    print(predicted_saturation(pred, controllers,
                               scenario.vessel.limits.thrust_max).describe())
    if args.json:
        write_json(args.json, {"scenario": scenario.name, "plan": plan_to_json(plan),
                               "prediction": prediction_json(pred)})
    if args.png:
        from daemon.plots import plot_prediction

        plot_prediction(args.png, scenario, plan, pred, f"{scenario.name}: {format_plan(plan)}")
        print(f"wrote {args.png}")
    return 0
