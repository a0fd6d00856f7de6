"""`usv grid`: plan on a map of the 2D grid example (thesis 5.2, Algorithm 10), fly the plan."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from algorithms.grid2d.flight import FlightResult, fly
from algorithms.grid2d.grid_map import GridMap, load_grid_map
from algorithms.grid2d.prediction import PlanPrediction, predict_plan
from algorithms.grid2d.search import MAX_ITERATIONS, SearchResult, distance_to_goal, plan_grid
from algorithms.plan_io import format_probability
from daemon.errors import UserError
from tools.commands._shared import write_json


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `grid` subcommand."""
    p = sub.add_parser("grid", help="plan with learning on a 2D grid map (thesis 5.2)")
    p.add_argument("map", type=Path, help="grid map TOML file (see scenarios/grid/)")
    p.add_argument("--plan", help="evaluate this N/S/E/W plan instead of planning")
    p.add_argument("--p0", type=float, help="prior variance P0 of each gain (overrides the map)")
    p.add_argument("--w", type=float, help="measurement noise variance W (overrides the map)")
    p.add_argument("--mc", type=int, metavar="RUNS",
                   help="fly the plan RUNS times with true gains drawn from the prior")
    p.add_argument("--seed", type=int, default=0, help="Monte Carlo random seed (default 0)")
    p.add_argument("--max-iterations", type=int, default=MAX_ITERATIONS,
                   help=f"give up planning after this many iterations (default {MAX_ITERATIONS})")
    p.add_argument("--png", type=Path, help="draw the map and the plan to this PNG file")
    p.add_argument("--json", type=Path, help="write the numbers to this JSON file")
    p.set_defaults(func=run)


def _check_flags(args: argparse.Namespace) -> None:
    for flag, value in (("--p0", args.p0), ("--w", args.w)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise UserError(f"{flag} must be a positive number, got {value}")
    if args.mc is not None and args.mc < 1:
        raise UserError(f"--mc must be a positive number of runs, got {args.mc}")
    if args.max_iterations < 1:
        raise UserError(f"--max-iterations must be positive, got {args.max_iterations}")


def report(grid: GridMap, pred: PlanPrediction, search: SearchResult | None,
           flights: FlightResult | None) -> str:
    """What a person reads: the plan, its prediction, the search and the flights."""
    final = pred.final
    shortest = int(distance_to_goal(grid)[grid.start])
    extra = final.steps - shortest
    lines = [
        f"map {grid.name}: start {list(grid.start)}, goal {list(grid.goal)}, "
        f"P0 = {grid.prior_variance:g}, W = {grid.noise_variance:g}, gains {list(grid.gains)}",
        f"plan {pred.plan}: T = {final.steps} steps (shortest free path {shortest}"
        + (f", {extra} more to practice)" if extra else ")"),
        f"predicted Phit = {format_probability(final.phit)}, cost T/(1-Phit) = {final.cost:.3f}",
    ]
    if search is not None:
        lines.append(f"search: {search.iterations} iterations in {search.seconds:.3f} s")
    if flights is not None:
        low, high = flights.interval()
        lines.append(f"Monte Carlo: {flights.collisions} of {flights.runs} runs hit a wall, "
                     f"{100 * flights.rate:.1f}% (95% interval {100 * low:.1f}-"
                     f"{100 * high:.1f}%)")
    return "\n".join(lines)


def result_json(grid: GridMap, pred: PlanPrediction, search: SearchResult | None,
                flights: FlightResult | None) -> dict:
    """The numbers of ``report`` and the prediction at every step."""
    final = pred.final
    data = {
        "map": grid.name,
        "prior_variance": grid.prior_variance,
        "noise_variance": grid.noise_variance,
        "gains": list(grid.gains),
        "plan": pred.plan,
        "steps": final.steps,
        "phit": final.phit,
        "cost": final.cost,
        "search": None if search is None else {"iterations": search.iterations,
                                                "seconds": search.seconds},
        "prediction": {
            "cells": pred.cells.tolist(),
            "gain_variance": pred.gain_variance.tolist(),
            "error_variance": pred.error_variance.tolist(),
            "step_hit": pred.step_hit.tolist(),
        },
        "monte_carlo": None,
    }
    if flights is not None:
        data["monte_carlo"] = {"runs": flights.runs, "collisions": flights.collisions,
                               "rate": flights.rate, "interval_95": list(flights.interval())}
    return data


def run(args: argparse.Namespace) -> int:
    """Plan (or evaluate --plan), print, fly with --mc, write the PNG and JSON asked for."""
    _check_flags(args)
    grid = load_grid_map(args.map).with_learning(args.p0, args.w)
    search = None
    if args.plan is None:
        search = plan_grid(grid, args.max_iterations)
        pred = search.prediction
    else:
        pred = predict_plan(grid, args.plan)
    flights = None
    if args.mc is not None:
        flights = fly(grid, pred.plan, args.mc, np.random.default_rng(args.seed))
    print(report(grid, pred, search, flights))
    if args.json:
        write_json(args.json, result_json(grid, pred, search, flights))
        print(f"wrote {args.json}")
    if args.png:
        from tools.plots.grid_plots import plot_grid_plan

        title = (f"{grid.name}: {pred.plan}, predicted Phit {format_probability(pred.final.phit)}"
                 + ("" if flights is None else f", measured {100 * flights.rate:.1f}% "
                    f"of {flights.runs} runs")
                 + f"\nP0 = {grid.prior_variance:g}, W = {grid.noise_variance:g}")
        plot_grid_plan(args.png, grid, pred, title, flights)
        print(f"wrote {args.png}")
    return 0
