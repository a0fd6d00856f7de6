"""The 2D grid example's predictions against 10,000 flown runs, and the planner's effort.

First Figure 5-3: plan EEENNNWSWN, b = (1, -1), P0 = 0.1 I, W = 0.01, no walls; the
predicted gain variance E[P_k] (5.13) beside the measured mean squared estimate error.
For each map of scenarios/grid/ (thesis 5.2): the planner's plan and the shortest plan,
predicted Phit (5.16)-(5.19) beside the collision rate of RUNS flights with true gains drawn
about the estimate, b ~ N(b_hat_0, P0) (``algorithms.grid2d.flight``), with its 95% Wilson
interval; then Algorithm 10's iterations and time with dominance pruning against the whole
tree (``prune=False``), measured in this process (thesis: 2,372 iterations, 0.653 s for its
hallway, Java on a 2.33 GHz Core 2 Duo).

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/grid_montecarlo.py [RUNS]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from algorithms.grid2d.flight import fly
from algorithms.grid2d.grid_map import GridMap, grid_map_from_dict, load_grid_map
from algorithms.grid2d.prediction import predict_plan
from algorithms.grid2d.search import plan_grid

GRID = Path(__file__).resolve().parents[1] / "scenarios" / "grid"
CASES = [  # map, P0 and W (None: the map's), plans to fly besides the planner's
    ("wall", None, None, ["EEEEN", "SENEEEN"]),
    ("hallway", None, None, ["EEEEEENNN"]),
    ("hallway", 0.01, None, []),
    ("open", None, None, ["EEEEEENNN", "ESENEEEENNN"]),
    ("open", 0.1, 0.01, []),
]


def flown(grid: GridMap, plan: str, runs: int, seed: int) -> str:
    pred = predict_plan(grid, plan).final.phit
    flights = fly(grid, plan, runs, np.random.default_rng(seed))
    low, high = flights.interval()
    gap = 100 * (flights.rate - pred)
    return (f"  {plan:14s} predicted {100 * pred:5.1f}%  measured {100 * flights.rate:5.1f}% "
            f"[{100 * low:4.1f}, {100 * high:4.1f}]  gap {gap:+5.1f} points")


FIGURE_5_3 = {"start": [0, 0], "goal": [2, 4], "x_cells": [-1, 4], "y_cells": [-1, 4],
              "gains": [1.0, -1.0], "prior_variance": 0.1, "noise_variance": 0.01}


def figure_5_3(runs: int) -> None:
    grid = grid_map_from_dict(FIGURE_5_3, "Figure 5-3")
    plan = "EEENNNWSWN"
    predicted = predict_plan(grid, plan).gain_variance
    flights = fly(grid, plan, runs, np.random.default_rng(99))
    measured = np.mean((flights.estimates - flights.true_gains[:, None, :]) ** 2, axis=0)
    print(f"Figure 5-3: {plan}, b = (1, -1), P0 = 0.1, W = 0.01, {runs} runs: "
          "E[P_k] predicted / measured")
    for ch, name in enumerate(("b_x", "b_y")):
        cells = "  ".join(f"{p:.5f}/{m:.5f}" for p, m in zip(predicted[:, ch], measured[:, ch],
                                                          strict=True))
        ratio = predicted[:, ch] / measured[:, ch]
        print(f"  {name}: {cells}\n       ratio {ratio.min():.3f}-{ratio.max():.3f}")


def main(runs: int) -> None:
    figure_5_3(runs)
    print(f"predicted Phit against {runs} flights (true gains b ~ N(b_hat_0, P0))")
    for seed, (name, P0, W, extra) in enumerate(CASES):
        grid = load_grid_map(GRID / f"{name}.toml").with_learning(P0, W)
        result = plan_grid(grid)
        print(f"{name}, P0 = {grid.prior_variance:g}, W = {grid.noise_variance:g}: planner "
              f"{result.prediction.plan} ({result.iterations} iterations)")
        for plan in dict.fromkeys([result.prediction.plan, *extra]):
            print(flown(grid, plan, runs, seed))
    print("\nAlgorithm 10: dominance-pruned search against the whole tree, same process")
    for name, P0, W, _ in CASES:
        grid = load_grid_map(GRID / f"{name}.toml").with_learning(P0, W)
        pruned, plain = plan_grid(grid), plan_grid(grid, prune=False)
        same = abs(pruned.prediction.final.cost - plain.prediction.final.cost) < 1e-9
        print(f"  {name:8s} P0 {grid.prior_variance:<5g} W {grid.noise_variance:<5g} pruned "
              f"{pruned.iterations:6d} it {pruned.seconds:7.3f} s | whole tree "
              f"{plain.iterations:6d} it {plain.seconds:7.3f} s | time ratio "
              f"{plain.seconds / pruned.seconds:5.1f} | same cost {same}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 10_000)
