"""Does a heavier LQR input weight keep the real actuator within its limits? (issue 13,
"feedback within the limits"). The SITL mission's plan on the real actuator with the
vessel's input weight r scaled by 1, 10 and 100: the predicted and measured fraction of
commands above the thrust limit, the prediction's worst cross-track and heading
disagreement with a RUNS-run Monte Carlo, its largest predicted cross-track sd and the
median flown duration against the planned one.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/input_weight_saturation.py [RUNS]
"""

from __future__ import annotations

import sys
from dataclasses import replace

import numpy as np

from algorithms.error_stats import CROSS, HEADING, plan_controllers, predict
from algorithms.plan_io import parse_plan
from algorithms.saturation import predicted_saturation
from algorithms.scenario import load_scenario
from sim.montecarlo import run_plan
from sim.validation import compare

PLAN = "ec5c5a5aw(4.5,-1)"


def main(runs: int) -> None:
    base = load_scenario("scenarios/eccbaw.toml")
    plan = base.plan(*parse_plan(PLAN))
    print(f"{PLAN} ({plan.duration:.1f} s) on the real actuator, {runs} runs")
    for scale in (1.0, 10.0, 100.0):
        w = base.vessel.control
        vessel = replace(base.vessel, control=replace(w, r=tuple(scale * x for x in w.r)))
        ctrls = plan_controllers(vessel, plan)
        pred = predict(plan, vessel, controllers=ctrls)
        sat = predicted_saturation(pred, ctrls, vessel.limits.thrust_max)
        mc = run_plan(plan, ctrls, vessel, runs=runs, samples=(pred.maneuver, pred.tau),
                      seed=3)
        cross = compare(pred, mc, "cross", floor=0.1 * float(pred.std(CROSS).max()))
        heading = compare(pred, mc, "heading", floor=0.1 * float(pred.std(HEADING).max()))
        print(f"  r x{scale:<4g} saturated predicted {sat.expected_fraction:5.1%} (peak mean "
              f"command {sat.peak:.2f}) measured {mc.saturated_fraction:5.1%} | cross sd "
              f"{cross.worst_std_ratio:5.1%} mean {cross.worst_mean_gap:.2f} sd | heading sd "
              f"{heading.worst_std_ratio:5.1%} mean {heading.worst_mean_gap:.2f} sd | largest "
              f"cross-track sd {pred.std(CROSS).max():.3f} m | flown "
              f"{np.nanmedian(mc.durations):.1f} s", flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 300)
