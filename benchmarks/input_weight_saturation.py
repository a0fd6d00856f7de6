"""Feedback within the thrust limit (issue 13 item 2): the exceedance rule's input weights
and the prediction that carries the remaining saturation, against the limited vessel.

The SITL mission's plan on the real actuator (thrust limit, 95 deg/s servo, the executor's
pacing) at the vessel's noise and at three times it, each with the thesis's weights
(``exceedance = 1``: r as in A.5-A.7) and with the rule (``control.scaled_gain``: r scaled
per maneuver until its stationary command exceeds the limit at most the target fraction of
the time), and once with an unlimited servo slew rate (what the unmodelled slew limit
costs). Printed per row: the input weight factor on trim b, the predicted and measured
fraction of commands above the limit, the prediction's worst cross-track and heading
disagreement with a RUNS-run Monte Carlo (all samples | farther than 1 s from a switch),
its largest predicted cross-track sd and the median flown duration.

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
ROWS = ((1.0, 1.0, False), (1.0, 0.05, False), (1.0, 0.05, True), (3.0, 1.0, False),
        (3.0, 0.05, False), (3.0, 0.01, False))
"""(noise_scale, exceedance target, unlimited slew rate)."""


def main(runs: int) -> None:
    base = load_scenario("scenarios/eccbaw.toml")
    plan = base.plan(*parse_plan(PLAN))
    switches = np.cumsum([m.duration for m in plan.maneuvers])[:-1]
    print(f"{PLAN} ({plan.duration:.1f} s) on the real actuator, {runs} runs; sd: worst "
          "|sd_pred/sd_mc - 1|, mean: worst gap in sd (all | >1 s from a switch)")
    for noise, target, fast_servo in ROWS:
        vessel = base.vessel.with_noise_scale(noise)
        vessel = replace(vessel, control=replace(vessel.control, exceedance=target))
        truth = replace(vessel, limits=replace(vessel.limits, azimuth_rate_rad_s=1e6)) if (
            fast_servo) else vessel
        ctrls = plan_controllers(vessel, plan)
        pred = predict(plan, vessel, controllers=ctrls)
        sat = predicted_saturation(pred, ctrls, vessel.limits.thrust_max)
        mc = run_plan(plan, ctrls, truth, runs=runs, samples=(pred.maneuver, pred.tau),
                      seed=3)
        away = np.min(np.abs(pred.t[:, None] - switches[None, :]), axis=1) > 1.0
        cells = []
        for name, i in (("cross", CROSS), ("heading", HEADING)):
            floor = 0.1 * float(pred.std(i).max())
            a, b = (compare(pred, mc, name, floor=floor, keep=k) for k in (None, away))
            cells.append(f"{name} sd {a.worst_std_ratio:5.1%}|{b.worst_std_ratio:5.1%} mean "
                         f"{a.worst_mean_gap:.2f}|{b.worst_mean_gap:.2f}")
        scale = next(c.input_scale for c, m in zip(ctrls, plan.maneuvers, strict=True)
                     if m.letter in "bw")
        servo = " servo unlimited" if fast_servo else ""
        print(f"  noise x{noise:g} exceedance {target:<4g}{servo}: r x{scale:.2f} on b | "
              f"saturated predicted {sat.expected_fraction:5.1%} "
              f"measured {mc.saturated_fraction:5.1%} | {' | '.join(cells)} | largest "
              f"cross-track sd {pred.std(CROSS).max():.3f} m | flown "
              f"{np.nanmedian(mc.durations):.1f} s", flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 300)
