"""`usv plan`: the robust A* planner (Algorithm 8) on a scenario; with ``--learn`` the
integrated planner (Algorithm 11), its Phit including the free parameters' model uncertainty
by Gauss-Hermite quadrature and the learning the plan itself predicts (thesis 5.3-5.4)."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from algorithms.free_parameters import ModelUncertainty
from algorithms.model import PARAM_INDEX
from algorithms.plan_io import format_plan, format_probability, plan_to_json
from algorithms.planner import MAX_ITERATIONS, PlanningProblem, Termination, plan, warm_up
from algorithms.scenario import Scenario, load_scenario
from daemon.errors import UserError
from daemon.model_store import ModelFileError, read_model
from tools.commands._shared import parse_learn, write_json
from tools.commands.predict import prediction_json
from tools.progress import status


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `plan` subcommand."""
    p = sub.add_parser("plan", help="find the least-cost plan to the scenario's goal")
    p.add_argument("scenario", help="scenario TOML file (see scenarios/)")
    p.add_argument("--time-only", action="store_true",
                   help="minimise the duration alone, ignoring the collision probability")
    p.add_argument("--max-iterations", type=int, default=MAX_ITERATIONS,
                   help=f"search budget in expansions (default {MAX_ITERATIONS})")
    p.add_argument("--budget", type=float, metavar="S",
                   help="stop the search after S seconds with the best plan so far and "
                        "print its bound on the cost")
    p.add_argument("--png", type=Path, help="write the map, search tree and plan to this PNG")
    p.add_argument("--json", type=Path,
                   help="write the plan (accepted by usv predict/mc --plan) to this JSON")
    p.add_argument("--learn", metavar="NAME=SD,...",
                   help="plan with these free parameters' model uncertainty (a priori sd, "
                        "e.g. b3=0.05) and the learning the plan predicts (Algorithm 11)")
    p.add_argument("--quadrature", metavar="N",
                   help=f"Gauss-Hermite points per free parameter (default {QUADRATURE})")
    p.add_argument("--prior", type=Path, metavar="FILE",
                   help="learned-model file (the daemon's learned_model.json) whose estimate "
                        "is the free parameters' mean (default: the vessel file's values)")
    p.set_defaults(func=run)


QUADRATURE = 2
MAX_POINTS = 1000
"""Most quadrature points (n_H^m) ``--quadrature`` may ask for."""


def model_uncertainty(args: argparse.Namespace, scenario: Scenario
                      ) -> tuple[Scenario, ModelUncertainty | None]:
    """``--learn``, ``--quadrature`` and ``--prior``: the scenario with the prior's estimate
    and the free parameters' uncertainty (None without ``--learn``); UserError naming the
    flag for bad input."""
    if args.learn is None:
        for flag in ("quadrature", "prior"):
            if getattr(args, flag) is not None:
                raise UserError(f"--{flag} needs --learn (the free parameters)")
        return scenario, None
    prior_sd = parse_learn(args.learn)
    text = QUADRATURE if args.quadrature is None else args.quadrature
    try:
        order = int(text)
    except ValueError:
        raise UserError(f"--quadrature '{text}' is not a whole number of points") from None
    if order < 1 or order ** len(prior_sd) > MAX_POINTS:
        raise UserError(f"--quadrature must be at least 1 and give at most {MAX_POINTS} "
                        f"points ({len(prior_sd)} free parameters), got {order}")
    if args.prior is not None:
        try:
            stored = read_model(args.prior)
        except (OSError, UnicodeDecodeError, ModelFileError) as exc:
            raise UserError(f"--prior {args.prior}: {exc}") from None
        if stored.vessel != scenario.vessel.name:
            raise UserError(f"--prior {args.prior} is for vessel '{stored.vessel}', not "
                            f"'{scenario.vessel.name}'")
        free = np.array([PARAM_INDEX[n] for n in prior_sd])
        beta = scenario.vessel.beta.copy()
        beta[free] = stored.beta[free]
        try:
            scenario = replace(scenario, vessel=scenario.vessel.with_beta(beta))
        except ValueError as exc:
            raise UserError(f"--prior {args.prior}: {exc}") from None
    names = tuple(prior_sd)
    return scenario, ModelUncertainty(names, np.diag([prior_sd[n] ** 2 for n in names]),
                                      order=order)


def run(args: argparse.Namespace) -> int:
    """Plan, print a summary, write the PNG and JSON asked for."""
    if args.max_iterations < 1:
        raise UserError(f"--max-iterations must be at least 1, got {args.max_iterations}")
    if args.budget is not None and not args.budget > 0:
        raise UserError(f"--budget must be a positive number of seconds, got {args.budget}")
    scenario, uncertainty = model_uncertainty(args, load_scenario(args.scenario))
    problem = PlanningProblem.from_scenario(scenario, max_iterations=args.max_iterations,
                                            uncertainty=uncertainty)
    with status("loading the planner's compiled kernels (the first run compiles them, "
                "up to a minute)"):
        loaded = warm_up(uncertainty is not None)
    with status(f"planning (up to {args.max_iterations} expansions)"):
        result = plan(problem, time_only=args.time_only, termination=None if (
            args.budget is None) else Termination(budget_s=args.budget))
    print(f"plan {format_plan(result.plan)}: {result.duration:.1f} s, "
          f"predicted Phit {format_probability(result.p_hit)}, cost {result.cost:.1f} s")
    if result.risk is not None:
        risk = result.risk
        print(f"model uncertainty: Phit {format_probability(result.p_hit)} with it, "
              f"{format_probability(result.phit_known)} were the model known; "
              f"{len(risk.weights)} quadrature points (n_H = {uncertainty.order}), "
              f"{result.unstable_points} unstable")
        for i, name in enumerate(risk.names):
            print(f"  {name} = {scenario.vessel.param(name):.5g}: sd "
                  f"{risk.parameter_sd[0, i]:.4g} a priori, {risk.parameter_sd[-1, i]:.4g} "
                  "predicted at the plan's end")
    elif args.time_only and uncertainty is not None:
        print("--time-only ignores --learn: the time-only plan has no risk to weigh")
    print(f"predicted P_goal {format_probability(result.p_goal)} (ending within "
          f"{problem.success_radius:g} m of the goal; cost = T / ((1 - Phit) P_goal))")
    print(f"{result.iterations} iterations in {result.wall_time_s:.2f} s "
          f"({1e3 * result.wall_time_s / max(result.iterations, 1):.1f} ms per iteration; "
          f"{loaded:.2f} s before it to load the compiled planner)")
    spent = "" if args.budget is None or result.wall_time_s < args.budget else (
        f"budget of {args.budget:g} s spent: ")
    print("the least-cost plan (bound 1.000)" if result.bound == 1.0 else
          f"{spent}may be off by up to {100 * (result.bound - 1):.1f}%: cost at most "
          f"{result.bound:.3f} times the least")
    print(result.saturation.describe())
    if args.json:
        write_json(args.json, plan_to_json(
            result.plan, scenario=scenario.name, p_hit=result.p_hit, cost=result.cost,
            p_goal=result.p_goal, time_only=args.time_only, iterations=result.iterations,
            saturation=result.saturation.to_json(),
            prediction=prediction_json(result.prediction),
            **({} if result.risk is None else {
                "p_hit_known": result.phit_known,
                "model_uncertainty": result.risk.to_json()})))
        print(f"wrote {args.json}")
    if args.png:
        from tools.plots.plan_plots import plot_plan_result

        plot_plan_result(args.png, scenario, result)
        print(f"wrote {args.png}")
    return 0
