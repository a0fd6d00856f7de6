"""`usv plan`: the robust A* planner (Algorithm 8) on a scenario."""

from __future__ import annotations

import argparse
from pathlib import Path

from algorithms.plan_io import format_plan, format_probability, plan_to_json
from algorithms.planner import MAX_ITERATIONS, PlanningProblem, Termination, plan, warm_up
from algorithms.scenario import load_scenario
from daemon.errors import UserError
from tools.commands._shared import write_json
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
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Plan, print a summary, write the PNG and JSON asked for."""
    if args.max_iterations < 1:
        raise UserError(f"--max-iterations must be at least 1, got {args.max_iterations}")
    if args.budget is not None and not args.budget > 0:
        raise UserError(f"--budget must be a positive number of seconds, got {args.budget}")
    scenario = load_scenario(args.scenario)
    problem = PlanningProblem.from_scenario(scenario, max_iterations=args.max_iterations)
    with status("loading the planner's compiled kernels (the first run compiles them, "
                "up to a minute)"):
        loaded = warm_up()
    with status(f"planning (up to {args.max_iterations} expansions)"):
        result = plan(problem, time_only=args.time_only, termination=None if (
            args.budget is None) else Termination(budget_s=args.budget))
    print(f"plan {format_plan(result.plan)}: {result.duration:.1f} s, "
          f"predicted Phit {format_probability(result.p_hit)}, cost {result.cost:.1f} s")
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
            prediction=prediction_json(result.prediction)))
        print(f"wrote {args.json}")
    if args.png:
        from tools.plots.plan_plots import plot_plan_result

        plot_plan_result(args.png, scenario, result)
        print(f"wrote {args.png}")
    return 0
