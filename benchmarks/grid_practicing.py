"""The condition for practicing (5.26) against the planner's own choice (thesis 5.2.8, Fig. 5-7).

On the wall map of Figure 5-6, at a 31 x 31 grid of (P0, W) (log-spaced, P0 0.01-100,
W 0.001-10): where (5.26) says the practicing plan SENEEEN beats EEEEN; where the full
prediction (5.10)-(5.19) of those two plans says so; and where Algorithm 10 returns a
plan longer than the shortest (it practices). Disagreements of (5.26) are then explained
by adding the practice step's own risk, which (5.26) leaves out, to (5.25). Writes the
(P0, W) map as a PNG.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/grid_practicing.py [out/grid_practicing.png]
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
from scipy.special import erfc

from algorithms.grid2d.grid_map import load_grid_map
from algorithms.grid2d.practicing import (
    phit_with_practice,
    phit_without_practice,
    practicing_pays,
)
from algorithms.grid2d.prediction import predict_plan
from algorithms.grid2d.search import distance_to_goal, plan_grid
from tools.plots.grid_plots import plot_practicing_map

ROOT = Path(__file__).resolve().parents[1]
WALL = ROOT / "scenarios" / "grid" / "wall.toml"
P0S = np.logspace(-2, 2, 31)
WS = np.logspace(-3, 1, 31)
D = 0.2          # the robot's clearance to the wall at the goal (m)
PRACTICE_D = 2.2  # its clearance after the practice step S
T0, DT = 5, 2


def main(png: Path) -> None:
    grid = load_grid_map(WALL)
    b = grid.gains[1]
    P0, W = np.meshgrid(P0S, WS, indexing="ij")
    condition = practicing_pays(P0, W, b, D, T0, DT)
    # (5.25) with the practice step's own risk, 1/2 erfc(2.2 |b| / sqrt(2 P0)), added
    phit_step = 0.5 * erfc(PRACTICE_D * abs(b) / np.sqrt(2.0 * P0))
    phit1 = 1.0 - (1.0 - phit_step) * (1.0 - phit_with_practice(P0, W, b, D))
    with_step = (T0 + DT) / (1.0 - phit1) < T0 / (1.0 - phit_without_practice(P0, b, D))
    two_plans = np.zeros_like(condition)
    planner = np.zeros_like(condition)
    plans: Counter[str] = Counter()
    iterations = []
    shortest = distance_to_goal(grid)[grid.start]
    t0 = time.perf_counter()
    for i, j in np.ndindex(condition.shape):
        g = grid.with_learning(P0[i, j], W[i, j])
        two_plans[i, j] = (predict_plan(g, "SENEEEN").final.cost
                           < predict_plan(g, "EEEEN").final.cost)
        result = plan_grid(g)
        planner[i, j] = result.prediction.final.steps > shortest
        plans[result.prediction.plan] += 1
        iterations.append(result.iterations)
    seconds = time.perf_counter() - t0
    n = condition.size
    print(f"wall map (Figure 5-6), {len(P0S)} x {len(WS)} = {n} points, "
          f"P0 {P0S[0]:g}-{P0S[-1]:g}, W {WS[0]:g}-{WS[-1]:g}")
    print(f"planner: {n} searches in {seconds:.2f} s, iterations median "
          f"{int(np.median(iterations))}, max {max(iterations)}")
    print(f"practicing: (5.26) at {condition.sum()} points, the two-plan prediction at "
          f"{two_plans.sum()}, the planner at {planner.sum()}")
    print(f"(5.26) agrees with the planner at {np.sum(condition == planner)} of {n}; "
          f"with the two-plan prediction at {np.sum(condition == two_plans)}; "
          f"the two-plan prediction with the planner at {np.sum(two_plans == planner)}")
    inner = P0 <= 10.0
    print(f"with P0 <= 10 only: (5.26) agrees with the planner at "
          f"{np.sum((condition == planner) & inner)} of {inner.sum()}")
    off = condition != planner
    print(f"disagreements: {off.sum()}, (5.26) practicing where the planner does not at "
          f"{np.sum(condition & ~planner)}, the reverse at {np.sum(~condition & planner)}")
    print(f"  with the practice step's own risk added to (5.25), {np.sum(with_step == planner)} "
          f"of {n} agree ({np.sum(off & (with_step == planner))} of the {off.sum()} "
          f"disagreements explained)")
    if off.any():
        risk = phit_step[off]
        print(f"  the practice step's own predicted risk at the disagreements: "
              f"{100 * risk.min():.1f}%-{100 * risk.max():.1f}%; the P0 there: "
              f"{P0[off].min():.3g}-{P0[off].max():.3g}")
    print("plans the planner chose:", ", ".join(f"{p} x{c}" for p, c in plans.most_common()))
    png.parent.mkdir(parents=True, exist_ok=True)
    plot_practicing_map(png, P0S, WS, condition, planner, (1.0, 0.1),
                        "Practicing on the wall map (Figure 5-7): (5.26) against Algorithm 10")
    print(f"wrote {png}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "out" / "grid_practicing.png")
