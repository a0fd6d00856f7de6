"""`usv predict`: the predicted mean path and error envelope of a plan (Algorithm 5), how
much of it the scenario's actuator cannot give (``algorithms.saturation``), and with
``--learn`` the predicted convergence of the free parameters (Algorithm 9, thesis 4.4)."""

from __future__ import annotations

import argparse

import numpy as np

from algorithms.convergence import ConvergencePrediction, learning_problem, predict_convergence
from algorithms.error_stats import (
    ALONG,
    CROSS,
    HEADING,
    ErrorPrediction,
    maneuver_dynamics,
    plan_controllers,
    predict,
)
from algorithms.maneuvers import Plan
from algorithms.plan_io import format_plan, plan_to_json
from algorithms.saturation import predicted_saturation
from algorithms.scenario import Scenario
from tools.commands._shared import (
    add_scenario_and_plan,
    check_learning_rate,
    check_positive,
    load_scenario_and_plan,
    parse_learn,
    prior_of,
    write_json,
)


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `predict` subcommand."""
    p = sub.add_parser("predict", help="predict a plan's mean path and error envelope")
    add_scenario_and_plan(p)
    p.add_argument("--dt", type=float, default=0.5, help="sample interval in seconds")
    add_learn_arguments(p)
    p.set_defaults(func=run)


def add_learn_arguments(p: argparse.ArgumentParser) -> None:
    """--learn and --rate, shared with `usv mc`."""
    p.add_argument("--learn", help="free parameters and their a priori sd, e.g. "
                   "a11=0.1,a33=1,b3=0.04: predict their convergence (the PNG then shows "
                   "one panel per parameter)")
    p.add_argument("--rate", type=float, default=1.0,
                   help="learning samples per second (default 1, as in the thesis's runs)")


def plan_convergence(scenario: Scenario, plan: Plan, learn: str, rate_hz: float, dt: float
                     ) -> ConvergencePrediction:
    """The predicted convergence of ``--learn``'s parameters over the plan, from the error
    prediction at ``dt`` and the plan's controllers on the scenario's vessel."""
    free, P0 = prior_of(parse_learn(learn))
    vessel = scenario.vessel
    controllers = plan_controllers(vessel, plan)
    dyns: dict[int, object] = {}
    dynamics = tuple(dyns.setdefault(id(c), maneuver_dynamics(vessel, c, vessel.W_nu))
                     for c in controllers)
    errors = predict(plan, vessel, dt=dt, controllers=controllers)
    problem = learning_problem(vessel, free, P0, rate_hz)
    return predict_convergence(plan, controllers, dynamics, errors, problem)


def convergence_json(pred: ConvergencePrediction) -> dict:
    """Per learning sample: time, maneuver, count and each parameter's predicted sd (JSON
    null where inverse-Wishart is undefined)."""
    def rows(x: np.ndarray) -> list:
        return [[None if not np.isfinite(v) else float(v) for v in row] for row in x]

    return {"parameters": list(pred.names), "prior_std": pred.prior_std.tolist(),
            "t": pred.t.tolist(), "maneuver": pred.maneuver.tolist(), "n": pred.n.tolist(),
            "maneuver_end": pred.maneuver_end.tolist(), "std": rows(pred.std),
            "std_inverse_wishart": rows(pred.std_iw)}


def convergence_table(plan: Plan, pred: ConvergencePrediction,
                      measured: np.ndarray | None = None) -> str:
    """Per maneuver end: each free parameter's predicted sd, correlated and inverse-Wishart
    (and the measured sd if given)."""
    head = f"{'maneuver':>8} {'t (s)':>6} {'N':>4}" + "".join(
        f" {name + ' sd':>10} {'(IW)':>9}" + (f" {'(MC)':>9}" if measured is not None else "")
        for name in pred.names)
    lines = [head, f"{'prior':>8} {0.0:6.1f} {0:4d}" + "".join(
        f" {sd:10.4g} {'':>9}" + ("" if measured is None else f" {'':>9}")
        for sd in pred.prior_std)]
    for i in np.flatnonzero(pred.maneuver_end):
        k = int(pred.maneuver[i])
        cells = ""
        for p in range(len(pred.names)):
            iw = pred.std_iw[i, p]
            cells += f" {pred.std[i, p]:10.4g} {iw:9.4g}" if np.isfinite(iw) else \
                f" {pred.std[i, p]:10.4g} {'-':>9}"
            if measured is not None:
                cells += f" {measured[i, p]:9.4g}"
        lines.append(f"{k + 1:>5} {plan.maneuvers[k].letter:>2} {pred.t[i]:6.1f} "
                     f"{int(pred.n[i]):4d}{cells}")
    return "\n".join(lines)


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
    check_positive(args.dt, "--dt", "seconds")
    if args.learn is not None:
        parse_learn(args.learn)
        check_learning_rate(args.rate)
    scenario, plan = load_scenario_and_plan(args)
    controllers = plan_controllers(scenario.vessel, plan)
    pred = predict(plan, scenario.vessel, dt=args.dt, controllers=controllers)
    print(summary(plan, pred))
    print(predicted_saturation(pred, controllers,
                               scenario.vessel.limits.thrust_max).describe())
    conv = None
    if args.learn is not None:
        conv = plan_convergence(scenario, plan, args.learn, args.rate, args.dt)
        print(f"predicted convergence, learning data at {args.rate:g} Hz:")
        print(convergence_table(plan, conv))
    if args.json:
        out = {"scenario": scenario.name, "plan": plan_to_json(plan),
               "prediction": prediction_json(pred)}
        if conv is not None:
            out["convergence"] = convergence_json(conv)
        write_json(args.json, out)
    if args.png and conv is not None:
        from tools.plots.convergence_plots import plot_convergence

        plot_convergence(args.png, conv, f"{scenario.name}: {format_plan(plan)}")
        print(f"wrote {args.png}")
    elif args.png:
        from tools.plots.plots import plot_prediction

        plot_prediction(args.png, scenario, plan, pred, f"{scenario.name}: {format_plan(plan)}")
        print(f"wrote {args.png}")
    return 0
