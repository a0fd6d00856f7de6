"""Algorithm 7 along a long straight wall against Monte Carlo: where its bias comes from.

islands_current's time-only plan (trim b down a 1.2 m gap, a current setting the vessel
toward the lower island) is predicted at 1.9x its measured collision rate. This benchmark
takes the same plan past one long wall instead of the islands (no corners), at several
clearances, and prints the predicted Phit with the gate spacing of (3.142) and with
sparser gates, beside the measured rate of the nonlinear plant (with and without its
quadratic drag) and its 95% interval. What it showed (3,000 runs): the ratio grows as the
wall recedes, 1.4x at 24% measured, 1.7x at 12.5%, 2.4x at 5.5% (without the plant's
drag 1.35-2.05x), and five times sparser gates still predict 1.3x at 12.5%. As far as
these numbers tell, two things: the hull corner's predicted tail is fatter than the
plant's (at one instant in the gap, 2.65% predicted beyond the wall against 2.17%
sampled, with mean and sd within 2%: its heading swing is linearised, sin psi < psi), and
at the (3.142) spacing the gates count the slow corner output's excursions more than once.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/wall_gates.py [RUNS]
"""

from __future__ import annotations

import sys

import numpy as np
from shapely.geometry import Polygon

from algorithms.collision import forward_sample_time, plan_collision_probability
from algorithms.error_stats import plan_controllers, predict
from algorithms.obstacles import Footprint, ObstacleMap
from algorithms.plan_io import parse_plan
from algorithms.scenario import load_scenario
from sim.collisions import clopper_pearson, hull_contact
from sim.montecarlo import run_plan
from sim.plant import with_drag

CLEARANCES = (0.55, 0.6, 0.65)
"""Wall edge at Y = -D (m); the hull's starboard side is at -0.125 on the reference."""
SPARSER = (1.0, 2.0, 5.0)
"""Gate spacings tried, in multiples of (3.142)'s."""


def main(runs: int) -> None:
    sc = load_scenario("scenarios/islands_current.toml")
    plan = sc.plan(*parse_plan("eb5b5b5b5b5b5b5b5b5"))
    footprint = Footprint()
    dt_obs = forward_sample_time(sc.vessel, 0.15)
    pred = predict(plan, sc.vessel)
    controllers = plan_controllers(sc.vessel, plan)
    print(f"islands_current's time-only plan {plan.duration:.0f} s past a wall from X = -1 to "
          f"8 m; {runs}-run Monte Carlo; gate spacing {dt_obs:.2f} s x {SPARSER}")
    for D in CLEARANCES:
        wall = ObstacleMap((Polygon([(-1.0, -D), (8.0, -D), (8.0, -D - 1.0), (-1.0, -D - 1.0)]),))
        predicted = [plan_collision_probability(plan, sc.vessel, wall, footprint,
                                                dt_obs=k * dt_obs) for k in SPARSER]
        cells = []
        for label, truth in (("plant", sc.vessel), ("no drag", with_drag(sc.vessel, 0.0))):
            mc = run_plan(plan, controllers, truth, runs=runs, samples=(pred.maneuver, pred.tau),
                          seed=4, contact=hull_contact(wall, footprint))
            hits = int(np.isfinite(mc.first_contact).sum())
            lo, hi = clopper_pearson(hits, runs)
            cells.append(f"{label} {hits / runs:6.2%} [{lo:.2%}, {hi:.2%}] "
                         f"ratio {predicted[0] / max(hits / runs, 1e-12):4.2f}")
        print(f"  wall at Y = -{D:.2f}: predicted " + " / ".join(f"{p:6.2%}" for p in predicted)
              + " | measured " + " | ".join(cells))


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 3000)
