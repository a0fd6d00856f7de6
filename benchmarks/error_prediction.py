"""Predicted error statistics against a Monte Carlo of the nonlinear plant (issue 2).

For each validation scenario: the prediction (relinearised at the mean, and the thesis's
single linearisation for comparison) beside a RUNS-run Monte Carlo of the true plant,
the worst disagreement of each error component, and the speed ratio measured in this
process. Then the commands above the vessel's thrust limit: the fraction of the plan's
time the predicted command distribution puts above it (``algorithms.saturation``, at the
planner's 0.5 s samples and at 0.1 s) against a Monte Carlo that counts them without
applying the limit; and the same plan on the vessel's real actuator (thrust limit,
95 deg/s servo), which the predictions do not model, where saturation feeds on itself.

Sensitivity rows: the plant with twice its quadratic drag (the model error the prediction
tolerates), without it, and with the controller at 50 Hz instead of the daemon's 10 Hz
(the prediction is continuous-time: the zero-order hold's lag shows in the heading mean of
the start from rest).

    .venv/bin/python benchmarks/error_prediction.py [RUNS]      (default 10000)
"""

from __future__ import annotations

import sys
import time

import numpy as np

from algorithms.error_stats import plan_controllers, predict
from algorithms.plan_io import format_plan, parse_plan
from algorithms.saturation import predicted_saturation
from algorithms.scenario import load_scenario
from sim.montecarlo import run_plan
from sim.plant import with_drag
from sim.validation import COMPONENTS, compare
from tools.progress import simulated

CASES = [
    ("scenarios/eccbaw.toml", "eccbaw"),
    ("scenarios/reverse.toml", "ehhdhh"),
    ("scenarios/waypoints.toml", "ew(3,2)w(6,0)w"),
]


def time_prediction(plan, vessel, controllers, repeats: int = 30) -> float:
    """Median wall time of one prediction with the plan's controllers designed (as the
    Monte Carlo is given them), in seconds."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        predict(plan, vessel, controllers=controllers)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def report(pred, mc, label: str) -> None:
    cells = []
    for name, index in COMPONENTS.items():
        a = compare(pred, mc, name, floor=0.1 * float(pred.std(index).max()))
        cells.append(f"{name} sd {a.worst_std_ratio:5.1%} mean {a.worst_mean_gap:4.2f}")
    print(f"  {label:<22s} " + " | ".join(cells))


def main(runs: int) -> None:
    print(f"worst |sd_pred/sd_mc - 1| and worst |mean_pred - mean_mc|/sd_mc, {runs} runs")
    for path, text in CASES:
        real = load_scenario(path).vessel  # the scenario's actuator: the vessel's own
        scenario = load_scenario(path).ideal_actuator()  # what the thesis's prediction assumes
        plan = scenario.plan(*parse_plan(text))
        vessel = scenario.vessel
        ctrls = plan_controllers(vessel, plan)
        pred = predict(plan, vessel)
        thesis = predict(plan, vessel, linearize="reference")
        with simulated(plan.duration, f"{scenario.name}: {runs} runs") as progress:
            mc = run_plan(plan, ctrls, vessel, runs=runs, samples=(pred.maneuver, pred.tau),
                          seed=7, progress=progress)
        t_pred = time_prediction(plan, vessel, ctrls)
        print(f"\n{scenario.name}: {format_plan(plan)} ({plan.duration:.1f} s)")
        report(pred, mc, "prediction")
        report(thesis, mc, "thesis linearisation")
        for scale, label in ((2.0, "plant drag x2 (+10%)"), (0.0, "plant w/o quad drag")):
            with simulated(plan.duration, f"{scenario.name}, {label}") as progress:
                mc_drag = run_plan(plan, ctrls, with_drag(vessel, scale), runs=runs,
                                   samples=(pred.maneuver, pred.tau), seed=7,
                                   progress=progress)
            report(pred, mc_drag, label)
        mc_fast = run_plan(plan, ctrls, vessel, runs=runs, samples=(pred.maneuver, pred.tau),
                           seed=7, control_dt=0.02)
        report(pred, mc_fast, "control at 50 Hz")
        print(f"  prediction {1e3 * t_pred:.1f} ms, {runs}-run Monte Carlo {mc.wall_time_s:.1f} s:"
              f" ratio {mc.wall_time_s / t_pred:,.0f}x")
        limit = real.limits.thrust_max
        counted = run_plan(plan, ctrls, vessel, runs=min(runs, 2000),
                           samples=(pred.maneuver, pred.tau), seed=7, count_above=limit)
        fine = predict(plan, vessel, controllers=ctrls, dt=0.1)
        coarse_over, fine_over = (predicted_saturation(x, ctrls, limit, paced=False)
                                  for x in (pred, fine))
        print(f"  commands above the thrust limit {limit:g}: predicted "
              f"{coarse_over.expected_fraction:.1%} (0.1 s samples "
              f"{fine_over.expected_fraction:.1%}), Monte Carlo {counted.saturated_fraction:.1%}")
        mc_real = run_plan(plan, ctrls, real, runs=min(runs, 2000),
                           samples=(pred.maneuver, pred.tau), seed=7)
        report(pred, mc_real, "real actuator")
        print(f"  real actuator: thrust saturated {mc_real.saturated_fraction:.1%} of commands, "
              f"servo slew-limited {mc_real.slew_limited_fraction:.1%} of steps")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 10000)
