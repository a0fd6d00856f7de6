"""Algorithm 7 along a long straight wall against Monte Carlo: where its bias comes from.

islands_current's time-only plan (trim b down a 1.2 m gap, a current setting the vessel
toward the lower island) is predicted at 1.9x its measured collision rate. This benchmark
takes the same plan past one long wall instead of the islands (no corners), at several
clearances, and prints the predicted Phit with the gate spacing of (3.142) and with
sparser gates, beside the measured rate of the nonlinear plant (with and without its
quadratic drag) and its 95% interval. What it showed (3,000 runs): the ratio grows as the
wall recedes, 1.4x at 24% measured, 1.7x at 12.5%, 2.4x at 5.5% (without the plant's
drag 1.35-2.05x), and five times sparser gates still predict 1.3x at 12.5%.

A one-off run with the kernel instrumented (not in this script) recorded each gate's
constraint rows and limits and tested the Monte Carlo's sampled errors against exactly
those linearised constraints at exactly those instants (4,000 runs, seed 4):

    wall at Y    gates (Alg. 7)   MC, gates' own events   MC, hull contact   Alg. 6 on the row
    -0.55        33.1%            26.3%                   24.9%              29.4%
    -0.60        21.8%            13.7%                   12.6%              17.7%
    -0.65        13.1%             6.6%                    4.7%               9.6%

So the linearised geometry and the gate instants are not the problem: the runs that
cross a gate's own line are about as many as the runs that touch. The gates' probability
calculus over-counts its own events, by 1.3-2x, more as the risk gets smaller; the
continuous-time absorption of Algorithm 6 applied to the dominant row (the stern corner
swinging with the heading error) over-counts too, but less.

With each gate conditioned on the previous one and the corners' constraints linearised
at their design points (issue 16) the prediction is 0.96-1.10x the plant's rate from 43%
to 6.6% and within 0.94-1.07x of the plant without drag at every clearance (5,000 runs);
the pre-fix column is the thesis's gates on the same plan.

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
from sim.collisions import clopper_pearson, hull_contact, verdict
from sim.montecarlo import run_plan
from sim.plant import with_drag

CLEARANCES = (0.5, 0.55, 0.6, 0.65, 0.7, 0.75)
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
    print("  predicted: gates conditioned on the previous one at spacings x "
          f"{SPARSER}, then the pre-fix unconditioned gates at (3.142)'s; ratios are the "
          "conditioned's (pre-fix's) at (3.142)'s spacing")
    for D in CLEARANCES:
        wall = ObstacleMap((Polygon([(-1.0, -D), (8.0, -D), (8.0, -D - 1.0), (-1.0, -D - 1.0)]),))
        predicted = [plan_collision_probability(plan, sc.vessel, wall, footprint,
                                                dt_obs=k * dt_obs) for k in SPARSER]
        pre_fix = plan_collision_probability(plan, sc.vessel, wall, footprint, dt_obs=dt_obs,
                                             refined=False)
        cells = []
        for label, truth in (("plant", sc.vessel), ("no drag", with_drag(sc.vessel, 0.0))):
            mc = run_plan(plan, controllers, truth, runs=runs, samples=(pred.maneuver, pred.tau),
                          seed=4, contact=hull_contact(wall, footprint))
            hits = int(np.isfinite(mc.first_contact).sum())
            lo, hi = clopper_pearson(hits, runs)
            rate = max(hits / runs, 1e-12)
            cells.append(f"{label} {hits / runs:6.2%} [{lo:.2%}, {hi:.2%}] ratio "
                         f"{predicted[0] / rate:4.2f} ({pre_fix / rate:4.2f}) "
                         f"{verdict(predicted[0], hits / runs)}")
        print(f"  wall at Y = -{D:.2f}: predicted " + " / ".join(f"{p:6.2%}" for p in predicted)
              + f" (pre-fix {pre_fix:6.2%})\n    measured " + "\n             ".join(cells))


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 5000)
