"""The integrated planner's speed (issue 15): two free parameters, n_H = 2 (4 points), on
every scenario in scenarios/, against the known-model planner in the same run (targets:
under 1 s per scenario and at most 4x the known-model planner; thesis: 15.1 s for 51
iterations with one parameter). The compiled kernels are loaded first (``warm_up``), each
plan is the fastest of ``--repeat`` runs.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/integrated_planner_speed.py \\
        [--learn b3=0.01,a33=0.02] [--quadrature 2] [--repeat 1]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from algorithms.free_parameters import ModelUncertainty
from algorithms.plan_io import format_plan
from algorithms.planner import PlanningProblem, PlanResult, plan, warm_up
from algorithms.scenario import load_scenario
from tools.commands._shared import parse_learn

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--learn", default="b3=0.01,a33=0.02")
    ap.add_argument("--quadrature", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    sds = parse_learn(args.learn)
    u = ModelUncertainty(tuple(sds), np.diag(np.array(list(sds.values())) ** 2),
                         order=args.quadrature)
    print(f"warm-up {warm_up(True):.2f} s; free {args.learn}, n_H = {args.quadrature} "
          f"({args.quadrature ** len(sds)} points)")
    print(f"{'scenario':20s} {'known s':>8s} {'it':>5s} {'integrated s':>12s} {'it':>5s} "
          f"{'ratio':>6s} {'ms/it':>6s}  same plan  Phit known -> integrated")
    for path in sorted((ROOT / "scenarios").glob("*.toml")):
        sc = load_scenario(path)

        def fastest(problem: PlanningProblem) -> PlanResult:
            return min((plan(problem) for _ in range(args.repeat)),
                       key=lambda r: r.wall_time_s)

        known = fastest(PlanningProblem.from_scenario(sc))
        integ = fastest(PlanningProblem.from_scenario(sc, uncertainty=u))
        same = format_plan(known.plan) == format_plan(integ.plan)
        print(f"{path.stem:20s} {known.wall_time_s:8.3f} {known.iterations:5d} "
              f"{integ.wall_time_s:12.3f} {integ.iterations:5d} "
              f"{integ.wall_time_s / known.wall_time_s:6.2f} "
              f"{1e3 * integ.wall_time_s / max(integ.iterations, 1):6.2f}  "
              f"{'yes' if same else 'no ':9s}  {known.p_hit:.4f} -> {integ.p_hit:.4f}"
              + ("" if same else f"  ({format_plan(integ.plan)})"))


if __name__ == "__main__":
    main()
