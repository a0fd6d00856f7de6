"""Integrated risk against the integrated Monte Carlo (issue 15, "Integrated risk is right").

Per scenario: the integrated planner's plan (Algorithm 11, b3 free with prior sd SD, second
order quadrature, learning at 1 Hz), its predicted Phit with model uncertainty and with the
model known, against RUNS runs of ``usv mc --learn`` (``tools.integrated_runs``: true b3
drawn from the prior per run, each run's learner redesigning its controllers after every
maneuver as the daemon does, hull contact every control period) with the Clopper-Pearson
95% interval; the verdict is the issue's (within 1.5x where the measured rate is above 1%).
Beside it, to tell the parts apart: the known-model Monte Carlo of the same plan (2,000 runs
of ``sim.montecarlo.run_plan`` on the estimate, no learning: Algorithm 7's own error), and
the share of the integrated runs whose true b3 has the estimate's opposite sign.
``--ideal`` flies the thesis's ideal actuator (no thrust limit, no servo slew).

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/integrated_montecarlo.py [RUNS]
        [SCENARIO ...] [--ideal]
"""

from __future__ import annotations

import sys
import time

import numpy as np

from algorithms.error_stats import plan_controllers, predict
from algorithms.free_parameters import ModelUncertainty
from algorithms.learning import a_priori
from algorithms.obstacles import ObstacleMap
from algorithms.plan_io import format_plan
from algorithms.planner import PlanningProblem, plan
from algorithms.scenario import load_scenario
from sim.collisions import clopper_pearson, hull_contact
from sim.montecarlo import run_plan
from tools.commands._shared import prior_of
from tools.commands.mc import integrated_risk
from tools.integrated_runs import integrated_runs

SCENARIOS = {"learn_passage": 0.03, "eccbaw": 0.03, "channel_turn": 0.02}
"""Scenario and b3's prior sd: small enough that no second-order point's loop is unstable
(b3 +- sd keeps the estimate's sign and a working yaw loop)."""


def verdict(pred: float, rate: float) -> str:
    """The issue's criterion."""
    if rate <= 0.01:
        return "measured <= 1%"
    return "within 1.5x" if 1 / 1.5 <= pred / rate <= 1.5 else "OUTSIDE 1.5x"


def main(runs: int, names: list[str], ideal: bool) -> None:
    print(f"integrated planner vs {runs}-run integrated Monte Carlo "
          f"({'ideal' if ideal else 'real'} actuator), b3 free")
    for name in names:
        sd = SCENARIOS[name]
        sc = load_scenario(f"scenarios/{name}.toml")
        sc = sc.ideal_actuator() if ideal else sc
        u = ModelUncertainty(("b3",), np.array([[sd**2]]))
        t0 = time.perf_counter()
        res = plan(PlanningProblem.from_scenario(sc, uncertainty=u))
        plan_s = time.perf_counter() - t0
        p = res.plan
        free, P0 = prior_of({"b3": sd})
        obstacles = ObstacleMap(sc.obstacles)
        problem = PlanningProblem.from_scenario(sc)
        risk = integrated_risk(sc, p, free, P0, 1.0)
        mc = integrated_runs(p, sc.vessel, a_priori(sc.vessel.beta, P0, free), obstacles,
                             problem.footprint, runs=runs, rate_hz=1.0, seed=7)
        lo, hi = mc.interval()
        pred = predict(p, sc.vessel)
        known = run_plan(p, plan_controllers(sc.vessel, p), sc.vessel, runs=2000,
                         samples=(pred.maneuver, pred.tau), seed=7,
                         contact=hull_contact(obstacles, problem.footprint))
        k_hits = int(np.isfinite(known.first_contact).sum())
        k_lo, k_hi = clopper_pearson(k_hits, 2000)
        flipped = mc.flipped(["b3"], sc.vessel.beta)
        ratio = risk.p_hit / mc.rate if mc.rate > 0 else float("nan")
        end_sd = res.parameter_sd.get("b3", float("nan"))
        print(f"  {name:14s} b3 sd {sd:g}: plan {format_plan(p)} ({p.duration:.1f} s, planned "
              f"in {plan_s:.1f} s)\n"
              f"    predicted {risk.p_hit:7.2%} (known model {res.phit_known:6.2%}, "
              f"{int(risk.unstable.sum())} unstable points, b3 sd at the end {end_sd:.3g})\n"
              f"    measured  {mc.rate:7.2%} [{lo:.2%}, {hi:.2%}] in {mc.wall_time_s:.0f} s, "
              f"ratio {ratio:.2f}  {verdict(risk.p_hit, mc.rate)}; final b3 error sd "
              f"{np.std(mc.final[:, 0] - mc.truth[:, 0], ddof=1):.3g}, "
              f"{mc.refused} updates refused\n"
              f"    known model: Monte Carlo {k_hits / 2000:.2%} [{k_lo:.2%}, {k_hi:.2%}] "
              f"against Algorithm 7's {res.phit_known:.2%}; {int(flipped.sum())} runs drew b3 > 0 "
              f"({int(mc.hit[flipped].sum())} collided)", flush=True)


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    main(int(args[0]) if args else 2000, args[1:] or list(SCENARIOS), "--ideal" in sys.argv)
