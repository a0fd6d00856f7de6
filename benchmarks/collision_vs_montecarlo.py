"""Collision predictions against Monte Carlo (issue 3).

1. Algorithm 6 on System 2 of 3.7.1 (Euler-Maruyama, 0.01 s steps): a constant wall and a
   sinusoidal constraint from t0 = 5 s; predicted and measured survival, worst gap.
2. Algorithm 7 on every planning scenario's robust and time-only plans against the
   nonlinear plant, hull contact tested every control period: Phit as the planner predicts
   it, the measured rate with its 95% Clopper-Pearson interval, and the ratio; then robust
   against time-only. On the scenarios' actuator, the vessel's real one; ``--ideal`` on the
   thesis's ideal actuator (``Scenario.ideal_actuator``). Phit is the planner's, each gate
   conditioned on the previous one (issue 16), beside the pre-fix unconditioned (3.144) of
   the same plan; the verdict is issue 16's target (``verdict``). ``--gates-only`` skips 1.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/collision_vs_montecarlo.py [RUNS] \
        [--ideal] [--gates-only]
"""

from __future__ import annotations

import sys

import numpy as np

from algorithms.collision import plan_collision_probability, survival_probability
from algorithms.error_stats import plan_controllers, predict
from algorithms.obstacles import ObstacleMap
from algorithms.plan_io import format_plan
from algorithms.planner import PlanningProblem, plan
from algorithms.scenario import load_scenario
from sim.collisions import clopper_pearson, hull_contact, verdict
from sim.montecarlo import run_plan
from sim.system2 import A2, W2, survival
from tools.progress import simulated

SCENARIOS = ["wall_backout", "islands_current", "narrow_passage", "channel_turn"]


def part1(runs: int) -> None:
    print(f"Algorithm 6 vs {runs}-run Monte Carlo of System 2 (constraint from t0 = 5 s)")
    t = np.arange(0.0, 40.0 + 1e-9, 0.01)
    on = t >= 5.0
    w = 2 * np.pi / 10.0
    cases = {
        "wall d0=0.10, to 25 s": (np.where(on, 0.1, np.inf), np.zeros_like(t), 25.0),
        "wall d0=0.20, to 25 s": (np.where(on, 0.2, np.inf), np.zeros_like(t), 25.0),
        "sinusoid 0.2+0.08 sin(2pi(t-5)/10), to 40 s": (
            np.where(on, 0.2 + 0.08 * np.sin(w * (t - 5)), np.inf),
            np.where(on, 0.08 * w * np.cos(w * (t - 5)), 0.0), 40.0),
    }
    for name, (d, d_dot, t_end) in cases.items():
        sel = t <= t_end + 1e-9
        pa = survival_probability(A2, W2, np.array([0, 0, 1.0, 0]), t[sel], d[sel], d_dot[sel])
        mc = survival(d[sel], t[sel], runs, seed=7)
        gap = pa - mc
        marks = "  ".join(f"t={x:g}: {pa[int(x / 0.01)]:.3f}/{mc[int(x / 0.01)]:.3f}"
                          for x in (5, 10, 15, 20, 25, 30, 35, 40) if x <= t_end)
        print(f"  {name}: worst |pred - MC| {100 * np.abs(gap).max():.2f} points at "
              f"t = {t[sel][np.argmax(np.abs(gap))]:.1f} s (MC se <= "
              f"{50 / np.sqrt(runs):.2f} points)\n    pred/MC {marks}")


def part2(runs: int, ideal: bool = False) -> None:
    print(f"\nAlgorithm 7 vs {runs}-run Monte Carlo of the nonlinear plant (hull contact, "
          f"{'ideal' if ideal else 'real'} actuator)")
    table = []
    for name in SCENARIOS:
        sc = load_scenario(f"scenarios/{name}.toml")
        sc = sc.ideal_actuator() if ideal else sc
        problem = PlanningProblem.from_scenario(sc)
        obstacles = ObstacleMap(sc.obstacles)
        rates = {}
        for time_only in (False, True):
            res = plan(problem, time_only=time_only)
            p = res.plan
            pred = predict(p, sc.vessel)
            with simulated(p.duration, f"{name}: {runs} runs") as progress:
                mc = run_plan(p, plan_controllers(sc.vessel, p), sc.vessel, runs=runs,
                              samples=(pred.maneuver, pred.tau), seed=11,
                              contact=hull_contact(obstacles, problem.footprint),
                              progress=progress)
            hits = int(np.isfinite(mc.first_contact).sum())
            lo, hi = clopper_pearson(hits, runs)
            rate = hits / runs
            rates[time_only] = (rate, lo, hi, res.duration, res.p_hit)
            pre_fix = plan_collision_probability(p, sc.vessel, obstacles, problem.footprint,
                                                 refined=False)
            ratio = res.p_hit / rate if rate > 0 else float("nan")
            print(f"  {name:16s} {'time-only' if time_only else 'robust':9s} "
                  f"{format_plan(p)}\n    T {res.duration:5.1f} s  predicted {res.p_hit:6.2%} "
                  f"(pre-fix {pre_fix:6.2%})  measured {rate:6.2%} [{lo:.2%}, {hi:.2%}]  "
                  f"ratio {ratio:5.2f} (pre-fix {pre_fix / rate if rate > 0 else np.nan:5.2f})"
                  f"  {verdict(res.p_hit, rate)}")
        table.append((name, rates[False], rates[True]))
    print("\nRobust vs time-only (measured collision rate, 95% interval)")
    print(f"  {'scenario':16s} {'robust T':>8s} {'rate':>22s} | {'time-only T':>11s} "
          f"{'rate':>22s} | {'longer':>7s} {'safer':>7s}")
    for name, (r, rlo, rhi, rT, _), (t, tlo, thi, tT, _) in table:
        safer = f"{t / r:6.1f}x" if r > 0 else "   inf"
        print(f"  {name:16s} {rT:7.1f}s {r:6.2%} [{rlo:6.2%},{rhi:6.2%}] | {tT:10.1f}s "
              f"{t:6.2%} [{tlo:6.2%},{thi:6.2%}] | {rT / tT - 1:+6.1%} {safer}")


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    n = int(args[0]) if args else 5000
    if "--gates-only" not in sys.argv[1:]:
        part1(10 * n)
    part2(n, ideal="--ideal" in sys.argv[1:])
