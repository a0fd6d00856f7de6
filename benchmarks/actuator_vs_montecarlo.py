"""Every scenario's robust plan on the vessel's real actuator against its prediction
(issue 13), with the ideal actuator's rows beside it for comparison.

For each scenario in ``scenarios/``: the robust plan (the search ignores the thrust limit,
so it is one plan for both actuators), its prediction, and a RUNS-run Monte Carlo of the
nonlinear plant with hull contact on the real actuator (thrust limit, 95 deg/s servo,
the executor's pacing) and on the ideal one, each against its own prediction (on the real
actuator the prediction carries the thrust limit and the pacing by statistical
linearisation, ``error_stats._saturated_step``). Printed per row: the worst cross-track and
heading |sd_pred / sd_mc - 1|, the worst cross-track and heading mean gap in sd (all
samples, and farther than 1 s from a planned switch), Phit predicted and measured, the
saturated fraction of commands predicted (``algorithms.saturation``) and measured (the
ideal rows count the commands above the real limit without applying it), the servo's
slew-limited fraction of steps, the median flown duration against the planned one, and
P_goal (the end within the goal tolerance) predicted and measured.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/actuator_vs_montecarlo.py [RUNS]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from algorithms.error_stats import CROSS, HEADING, plan_controllers, predict
from algorithms.obstacles import ObstacleMap
from algorithms.plan_io import format_plan
from algorithms.planner import PlanningProblem, plan
from algorithms.saturation import predicted_saturation
from algorithms.scenario import load_scenario
from sim.collisions import hull_contact
from sim.montecarlo import run_plan
from sim.validation import compare

ROOT = Path(__file__).resolve().parents[1]


def _away_from_switches(pred, plan_, margin: float = 1.0) -> np.ndarray:
    switches = np.cumsum([m.duration for m in plan_.maneuvers])[:-1]
    if not len(switches):
        return np.ones(len(pred.t), dtype=bool)
    return np.min(np.abs(pred.t[:, None] - switches[None, :]), axis=1) > margin


def main(runs: int) -> None:
    print(f"robust plan of every scenario, {runs}-run Monte Carlo per actuator; sd: worst "
          "|sd_pred/sd_mc - 1|; mean: worst gap in sd (all | >1 s from a switch)")
    head = (f"{'scenario':18s} {'actuator':8s} {'cross sd':>8s} {'head sd':>7s} "
            f"{'cross mean':>11s} {'head mean':>11s} {'Phit pred/MC':>15s} "
            f"{'sat pred/MC':>11s} {'slew':>5s} {'T flown/plan':>13s} {'P_goal pred/MC':>14s}")
    print(head)
    for path in sorted((ROOT / "scenarios").glob("*.toml")):
        real = load_scenario(path)
        problem = PlanningProblem.from_scenario(real)
        res = plan(problem)
        p = res.plan
        ctrls = plan_controllers(real.vessel, p)
        contact = hull_contact(ObstacleMap(real.obstacles), problem.footprint) if (
            real.obstacles) else None
        print(f"{real.name}: {format_plan(p)} ({p.duration:.1f} s)")
        limit = real.vessel.limits.thrust_max
        for label, sc in (("real", real), ("ideal", real.ideal_actuator())):
            t0 = time.perf_counter()
            # each actuator's own prediction (the real one carries the saturation) on the
            # same samples; the ideal one counts its commands above the real limit
            pred = predict(p, sc.vessel, controllers=ctrls)
            sat = predicted_saturation(pred, ctrls, limit, paced=label == "real")
            away = _away_from_switches(pred, p)
            mc = run_plan(p, ctrls, sc.vessel, runs=runs, samples=(pred.maneuver, pred.tau),
                          seed=11, contact=contact, count_above=limit)
            cells = []
            for name, i in (("cross", CROSS), ("heading", HEADING)):
                floor = 0.1 * float(pred.std(i).max())
                cells.append(compare(pred, mc, name, floor=floor))
                cells.append(compare(pred, mc, name, floor=floor, keep=away))
            cross, cross_away, heading, heading_away = cells
            rate = mc.collision_rate() if contact is not None else 0.0
            end = mc.pose[:, -1, :2]
            p_goal = float(np.mean(np.hypot(*(end - np.array(real.goal)).T)
                                   <= real.goal_tolerance))
            flown = float(np.nanmedian(mc.durations))
            print(f"  {'':16s} {label:8s} {cross.worst_std_ratio:8.1%} "
                  f"{heading.worst_std_ratio:7.1%} {cross.worst_mean_gap:5.2f}|"
                  f"{cross_away.worst_mean_gap:5.2f} {heading.worst_mean_gap:5.2f}|"
                  f"{heading_away.worst_mean_gap:5.2f} {res.p_hit:7.2%}/{rate:7.2%} "
                  f"{sat.expected_fraction:5.1%}/{mc.saturated_fraction:5.1%} "
                  f"{mc.slew_limited_fraction:5.1%} {flown:5.1f}/{p.duration:5.1f} s "
                  f"{res.p_goal:6.1%}/{p_goal:6.1%}"
                  f"  ({mc.unfinished} unfinished, {time.perf_counter() - t0:.0f} s)",
                  flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 2000)
