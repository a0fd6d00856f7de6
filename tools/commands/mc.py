"""`usv mc`: a Monte Carlo of the nonlinear plant executing a plan, beside the prediction.

With ``--learn`` the integrated mission (``tools.integrated_runs``): true parameters drawn
from the prior per run, the controllers relearned after every maneuver, the collision rate
against Phit; ``--learn --convergence`` is the convergence check of the learner alone."""

from __future__ import annotations

import argparse

import numpy as np

from algorithms.collision import plan_collision_probability
from algorithms.error_stats import plan_controllers, predict
from algorithms.learning import a_priori
from algorithms.maneuvers import Plan
from algorithms.model import PARAM_INDEX, PARAM_NAMES
from algorithms.model_uncertainty import ModelUncertainty, PlanRisk
from algorithms.obstacles import Footprint, ObstacleMap
from algorithms.plan_io import format_plan, format_probability, plan_to_json
from algorithms.planner import PlanningProblem, plan_risk_of
from algorithms.scenario import Scenario
from daemon.errors import UserError
from sim.convergence_runs import MeasuredConvergence, measure_convergence, sample_points
from sim.montecarlo import run_plan
from sim.validation import COMPONENTS, compare
from tools.commands._shared import (
    add_scenario_and_plan,
    check_learning_rate,
    check_positive,
    load_scenario_and_plan,
    parse_learn,
    prior_of,
    write_json,
)
from tools.commands.predict import (
    add_learn_arguments,
    convergence_json,
    convergence_table,
    plan_convergence,
    prediction_json,
)
from tools.integrated_runs import integrated_runs
from tools.learning_runs import PLANT_DT, sitl_learning_runs
from tools.progress import bar, simulated

ALONG_NOTE = (
    "         (a known limit, see the README: the along-track sd is about 1 cm and "
    "under-predicted\n          on the straights; the cross-track and heading lines are "
    "the checked ones)")
"""Printed under the along-track line: that its sd ratio is not a claim of the prediction."""


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `mc` subcommand."""
    p = sub.add_parser("mc", help="Monte Carlo of the true plant against the prediction")
    add_scenario_and_plan(p)
    p.add_argument("--runs", type=int, default=1000, help="number of runs (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--dt", type=float, default=0.5, help="sample interval in seconds")
    add_learn_arguments(p)
    p.add_argument("--convergence", action="store_true",
                   help="with --learn: the convergence check instead (estimates drawn around "
                        "the truth, batch learning, no controller update)")
    p.set_defaults(func=run)


def integrated_monte_carlo(args: argparse.Namespace, scenario: Scenario, plan: Plan) -> int:
    """``--learn``: true parameters drawn from the prior per run, the learner updating the
    controllers after every maneuver; the measured collision rate beside the prediction."""
    prior_sd = parse_learn(args.learn)
    free, P0 = prior_of(prior_sd)
    vessel = scenario.vessel
    prior = a_priori(vessel.beta, P0, free)
    obstacles, footprint = ObstacleMap(scenario.obstacles), Footprint()
    p_known = plan_collision_probability(plan, vessel, obstacles, footprint)
    risk = integrated_risk(scenario, plan, free, P0, args.rate)
    drawn = ", ".join(f"{n} ~ N({vessel.param(n):.4g}, {sd:.3g}^2)" for n, sd in prior_sd.items())
    print(f"plan {format_plan(plan)}: {args.runs} runs, true {drawn} per run, the learner "
          f"updating the controllers after every maneuver (data at {args.rate:g} Hz)")
    with bar(args.runs * len(plan.maneuvers), "maneuvers flown", "maneuver") as shown:
        mc = integrated_runs(plan, vessel, prior, obstacles, footprint, runs=args.runs,
                             rate_hz=args.rate, seed=args.seed,
                             progress=lambda _: shown.update(1))
    lo, hi = mc.interval()
    ratio = risk.p_hit / mc.rate if mc.rate > 0 else float("nan")
    unstable = int(risk.unstable.sum())
    print(f"predicted Phit {format_probability(risk.p_hit)} with model uncertainty (2nd-order "
          f"quadrature, {len(risk.weights)} points, {unstable} unstable; the learning the plan "
          f"predicts), {format_probability(p_known)} with the model known")
    print(f"measured  {format_probability(mc.rate)} [{format_probability(lo)}, "
          f"{format_probability(hi)}] 95% ({mc.collisions} of {mc.runs} runs touched an "
          f"obstacle) in {mc.wall_time_s:.1f} s; predicted / measured {ratio:.2f}")
    names = [n for n in PARAM_NAMES if free[PARAM_INDEX[n]]]  # beta order, as mc.truth
    for j, name in enumerate(names):
        err = mc.final[:, j] - mc.truth[:, j]
        print(f"learned   {name}: estimate - truth at the end sd {np.std(err, ddof=1):.3g} "
              f"(mean {np.mean(err):+.3g}), predicted sd {np.median(mc.final_std[:, j]):.3g} "
              "(median)")
    flipped = mc.flipped(names, vessel.beta)
    print(f"          alpha > 1 in {int(np.sum(mc.alpha > 1))} runs, {mc.refused} updates "
          f"refused; {int(flipped.sum())} runs drew an input gain of the other sign than its "
          f"estimate ({int(mc.hit[flipped].sum())} of them collided)")
    if args.json:
        write_json(args.json, {
            "scenario": scenario.name, "plan": plan_to_json(plan), "runs": args.runs,
            "seed": args.seed, "prior_std": prior_sd, "p_hit_known": p_known,
            "p_hit": risk.p_hit, "risk": risk.to_json(),
            "collisions": mc.collisions, "rate": mc.rate, "interval": [lo, hi],
            "truth": mc.truth.tolist(), "final": mc.final.tolist(),
            "final_std": mc.final_std.tolist(), "alpha": mc.alpha.tolist(),
            "refused": mc.refused})
    return 0


def integrated_risk(scenario: Scenario, plan: Plan, free: np.ndarray, P0: np.ndarray,
                    rate_hz: float) -> PlanRisk:
    """The plan's Phit with model uncertainty as the integrated planner scores it
    (``planner.plan_risk_of``: second-order quadrature over the free parameters, the
    learning the plan predicts at ``rate_hz``)."""
    names = tuple(n for n in PARAM_NAMES if free[PARAM_INDEX[n]])
    uncertainty = ModelUncertainty(names, P0[np.ix_(free, free)], 2, rate_hz)
    return plan_risk_of(PlanningProblem.from_scenario(scenario, uncertainty=uncertainty), plan)


def learning_monte_carlo(args: argparse.Namespace, scenario: Scenario, plan: Plan) -> int:
    """``--learn --convergence``: the learner on every run's noisy plant data against the
    predicted convergence (no controller update)."""
    conv = plan_convergence(scenario, plan, args.learn, args.rate, args.dt)
    free, P0 = prior_of(parse_learn(args.learn))
    vessel = scenario.vessel
    data = sitl_learning_runs(plan, plan_controllers(vessel, plan), vessel, vessel.W_s,
                              runs=args.runs, rate_hz=args.rate, seed=args.seed)
    measured = measure_convergence(data, vessel, vessel.beta, free, P0[np.ix_(free, free)],
                                   sample_points(conv), np.random.default_rng(args.seed + 1))
    print(f"plan {format_plan(plan)}: the learner on {args.runs} runs, data at {args.rate:g} Hz"
          " (a priori estimates drawn from N(truth, P0))")
    print(convergence_table(plan, conv, measured.std))
    if args.json:
        write_json(args.json, {
            "scenario": scenario.name, "plan": plan_to_json(plan), "runs": args.runs,
            "seed": args.seed, "predicted": convergence_json(conv),
            "measured": measured_json(measured)})
    if args.png:
        from tools.plots.convergence_plots import plot_convergence

        plot_convergence(args.png, conv, f"{scenario.name}: {format_plan(plan)}, "
                         f"{args.runs} Monte Carlo runs of the learner", measured)
        print(f"wrote {args.png}")
    return 0


def measured_json(measured: MeasuredConvergence) -> dict:
    """The measured sd with its 95% interval and run count, per learning sample."""
    def rows(x: np.ndarray) -> list:
        return [[None if not np.isfinite(v) else float(v) for v in row] for row in x]

    return {"std": rows(measured.std), "low": rows(measured.low), "high": rows(measured.high),
            "runs": measured.runs.tolist()}


def run(args: argparse.Namespace) -> int:
    """Run the Monte Carlo, print the agreement with the prediction, write PNG and JSON."""
    if args.runs < 2:
        raise UserError(f"--runs must be at least 2, got {args.runs}")
    check_positive(args.dt, "--dt", "seconds")
    if not round(args.dt / 0.02, 9).is_integer():
        raise UserError(f"--dt must be a multiple of the 0.02 s integration step, got {args.dt}")
    if args.learn is not None:
        parse_learn(args.learn)
        check_learning_rate(args.rate, PLANT_DT)
    elif args.convergence:
        raise UserError("--convergence needs --learn NAME=SD,...")
    scenario, plan = load_scenario_and_plan(args)
    if args.learn is not None and args.convergence:
        return learning_monte_carlo(args, scenario, plan)
    if args.learn is not None:
        return integrated_monte_carlo(args, scenario, plan)
    pred = predict(plan, scenario.vessel, dt=args.dt)
    with simulated(plan.duration, f"{args.runs} runs, plan time") as progress:
        mc = run_plan(
            plan,
            plan_controllers(scenario.vessel, plan),
            scenario.vessel,
            runs=args.runs,
            samples=(pred.maneuver, pred.tau),
            seed=args.seed,
            progress=progress,
        )
    print(f"plan {format_plan(plan)}: {args.runs} runs in {mc.wall_time_s:.2f} s")
    print(
        f"thrust saturated {100 * mc.saturated_fraction:.1f}% of commands, servo slew-limited "
        f"{100 * mc.slew_limited_fraction:.1f}% of steps, {mc.timeouts} maneuver timeouts, "
        f"{mc.unfinished} runs unfinished"
    )
    agreement = {}
    for name in COMPONENTS:
        peak = float(pred.std(COMPONENTS[name]).max())
        a = compare(pred, mc, name, floor=0.1 * peak)
        agreement[name] = a.__dict__
        print(
            f"{name:8s} worst |sd ratio - 1| {a.worst_std_ratio:6.1%} at {a.at_time_std:5.1f} s,"
            f" worst |mean gap|/sd {a.worst_mean_gap:5.2f} at {a.at_time_mean:5.1f} s"
            f" ({a.samples} samples, {a.excluded} near switches left out)"
        )
        if name == "along":
            print(ALONG_NOTE)
        if a.at_switches:
            unit, scale = ("deg", np.degrees(1.0)) if name == "heading" else ("mm", 1e3)
            print(f"         held at zero by the termination criterion at {a.at_switches} "
                  f"switches (the plan's end among them): Monte Carlo sd there up to "
                  f"{scale * a.switch_sd_mc:.2f} {unit} (one plant step past the "
                  f"criterion, more where a run was past the end when it armed)")
    if args.json:
        write_json(args.json, {
            "scenario": scenario.name,
            "plan": plan_to_json(plan),
            "runs": args.runs,
            "seed": args.seed,
            "predicted": prediction_json(pred),
            "measured": {"mean_e0": mc.mean().tolist(), "std_e0": mc.std().tolist()},
            "agreement": agreement,
            "saturated_fraction": mc.saturated_fraction,
            "slew_limited_fraction": mc.slew_limited_fraction,
        })
    if args.png:
        from tools.plots.plots import plot_prediction

        title = f"{scenario.name}: {format_plan(plan)}, {args.runs} Monte Carlo runs"
        plot_prediction(args.png, scenario, plan, pred, title, mc=mc)
        print(f"wrote {args.png}")
    return 0
