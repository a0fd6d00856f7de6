"""Table 5.1 of the thesis on the vessel: the quadrature's Phit against Monte Carlo (issue 15).

One plan (wall_backout's robust plan, the known-model planner's), on the thesis's ideal
actuator (``Scenario.ideal_actuator``: on the real one Algorithm 7 itself is 3x low, see
the README's measured predictions), learning off so that only the quadrature is tested:
the free parameters keep their prior N(estimate, P0) along the plan. For one free
parameter (b3) and two (a33, b3), Phit by Gauss-Hermite quadrature for n_H = 1..8
(``model_uncertainty.plan_risk``), each timed, against

- the same prediction integrated by Monte Carlo over the parameters: RUNS parameter vectors
  drawn from the prior, each point's Algorithm 7 Phit averaged (what the quadrature
  approximates; its 95% interval from the points' spread), and
- RUNS Monte Carlo runs of the nonlinear plant (``sim.montecarlo.run_plan`` with each run's
  own true parameters drawn from the prior, the controllers designed on the estimate), hull
  contact every control period, with the Clopper-Pearson 95% interval and its time.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/quadrature_table51.py [RUNS]
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace

import numpy as np

from algorithms.error_stats import predict
from algorithms.model_uncertainty import ModelUncertainty, hermite_rule, plan_risk
from algorithms.plan_io import format_plan
from algorithms.planner import PlanningProblem, _Search, plan
from algorithms.scenario import load_scenario
from sim.collisions import clopper_pearson, hull_contact
from sim.montecarlo import parameter_draws, run_plan
from tools.progress import simulated

SCENARIO = "wall_backout"
CASES = {"b3": {"b3": 0.012}, "a33, b3": {"a33": 0.03, "b3": 0.012}}


def _risk(search: _Search, p, x: np.ndarray, w: np.ndarray):
    ctrls = tuple(search.controllers[m.letter] for m in p.maneuvers)
    dyns = tuple(search.dyn[m.letter] for m in p.maneuvers)
    model = replace(search.risk, x=x, w=w)
    return plan_risk(p, model, search.obstacles, search.problem.footprint,
                     dt_obs=search.dt_obs, controllers=ctrls, dynamics=dyns)


def main(runs: int) -> None:
    sc = load_scenario(f"scenarios/{SCENARIO}.toml").ideal_actuator()
    known = plan(PlanningProblem.from_scenario(sc))
    p = known.plan
    print(f"{SCENARIO}: plan {format_plan(p)} ({p.duration:.1f} s), known-model Phit "
          f"{known.p_hit:.4f}; ideal actuator, learning off")
    for label, sds in CASES.items():
        names = tuple(sds)
        u = ModelUncertainty(names, np.diag(np.array(list(sds.values())) ** 2))
        search = _Search(PlanningProblem.from_scenario(sc, uncertainty=u), False)
        search.risk = replace(search.risk, learning=None)  # learning off
        print(f"\nfree {label}, prior sd " + ", ".join(f"{n} {s:g}" for n, s in sds.items()))
        _risk(search, p, *hermite_rule(2, len(names)))  # compile before timing
        print(f"  {'method':34s} {'Phit':>8s} {'time (s)':>9s}")
        for order in range(1, 9):
            x, w = hermite_rule(order, len(names))
            t0 = time.perf_counter()
            r = _risk(search, p, x, w)
            dt = time.perf_counter() - t0
            extra = f"  ({int(r.unstable.sum())} unstable)" if r.unstable.any() else ""
            print(f"  quadrature n_H = {order} ({len(w):3d} points)  {r.p_hit:8.4f} {dt:9.3f}"
                  + extra)
        rng = np.random.default_rng(5)
        x = rng.standard_normal((runs, len(names)))
        t0 = time.perf_counter()
        r = _risk(search, p, x, np.full(runs, 1.0 / runs))
        dt = time.perf_counter() - t0
        ph = r.p_hit_points
        half = 1.96 * ph.std(ddof=1) / np.sqrt(runs)
        print(f"  prediction over {runs} draws       {ph.mean():8.4f} {dt:9.3f}  95% "
              f"[{ph.mean() - half:.4f}, {ph.mean() + half:.4f}]")
        betas = parameter_draws(sc.vessel.beta, u.free, u.covariance, runs,
                                np.random.default_rng(6))
        ctrls = tuple(search.controllers[m.letter] for m in p.maneuvers)
        pred = predict(p, sc.vessel, controllers=ctrls)
        t0 = time.perf_counter()
        with simulated(p.duration, f"{label}: {runs} runs") as progress:
            mc = run_plan(p, ctrls, sc.vessel, runs=runs, samples=(pred.maneuver, pred.tau),
                          seed=7, contact=hull_contact(search.obstacles, search.problem.footprint),
                          progress=progress, betas=betas, keep_trajectories=0)
        dt = time.perf_counter() - t0
        hits = int(np.isfinite(mc.first_contact).sum())
        lo, hi = clopper_pearson(hits, runs)
        print(f"  Monte Carlo, plant, {runs} runs   {hits / runs:8.4f} {dt:9.3f}  95% "
              f"[{lo:.4f}, {hi:.4f}]  ({mc.timeouts} timeouts, {mc.unfinished} unfinished)")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 10000)
