"""Plans on the vessel's real actuator, with and without the executor's pacing.

The thesis's LQR gains ask for several times the thrust limit after a start from rest and
at each switch of turn direction (``algorithms.saturation``). The executor slows a
maneuver's clock by limit / |tau| while the command exceeds the limit
(``algorithms.execution``). For each plan, a RUNS-run Monte Carlo of the nonlinear plant:
with the ideal actuator the predictions assume, with the real one (thrust limit, 95 deg/s
servo) at the plan's rate, and with the real one paced. Printed: each run's largest
distance from the nominal path (median, 95th percentile), its end's distance from the
plan's end, how often the thrust saturated and the mean time the plan took.

    .venv/bin/python benchmarks/saturation_pacing.py [RUNS]      (default 500)
"""

from __future__ import annotations

import sys

import numpy as np

from algorithms.error_stats import plan_controllers, predict
from algorithms.plan_io import format_plan, parse_plan
from algorithms.scenario import load_scenario
from sim.montecarlo import run_plan
from sim.validation import path_deviation

CASES = [
    ("scenarios/eccbaw.toml", "eccbaw"),
    ("scenarios/eccbaw.toml", "ec5c5a5a5b5aw(4.5,-1)"),  # the SITL mission's plan
    ("scenarios/waypoints.toml", "ew(3,2)w(6,0)w"),
    ("scenarios/reverse.toml", "ehhdhh"),
]
TRACK_DT = 0.1  # run_plan keeps a trajectory point every 5 steps of 0.02 s


def row(label: str, mc, plan) -> str:
    dev = path_deviation(mc, plan)
    ends = np.array([t[np.isfinite(t[:, 0])][-1, :2] for t in mc.trajectories])
    miss = np.hypot(*(ends - plan.end[:2]).T)
    took = np.isfinite(mc.trajectories[:, :, 0]).sum(axis=1) * TRACK_DT
    return (f"  {label:<22s} path deviation p50 {np.median(dev):.3f} p95 "
            f"{np.percentile(dev, 95):.3f} m | end miss p50 {np.median(miss):.3f} p95 "
            f"{np.percentile(miss, 95):.3f} m | saturated {mc.saturated_fraction:5.1%} | "
            f"{took.mean():.1f} s")


def main(runs: int) -> None:
    for path, text in CASES:
        scenario = load_scenario(path).ideal_actuator()
        plan = scenario.plan(*parse_plan(text))
        vessel, real = scenario.vessel, load_scenario(path).vessel
        ctrls = plan_controllers(vessel, plan)
        pred = predict(plan, vessel, controllers=ctrls)
        kw = dict(runs=runs, samples=(pred.maneuver, pred.tau), seed=7, keep_trajectories=runs)
        print(f"\n{scenario.name}: {format_plan(plan)} (planned {plan.duration:.1f} s)")
        print(row("ideal actuator", run_plan(plan, ctrls, vessel, **kw), plan))
        print(row("real, plan's rate", run_plan(plan, ctrls, real, executor_thrust_max=np.inf,
                                                **kw), plan))
        print(row("real, paced", run_plan(plan, ctrls, real, **kw), plan))


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 500)
