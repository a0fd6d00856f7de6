"""Planner speed per scenario: iterations, wall time, ms per iteration, and the time-only
planner's time in the same run (issue 3; thesis 19-47 ms per iteration in 2009 Java).

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/planner_speed.py
"""

from __future__ import annotations

from algorithms.plan_io import format_plan
from algorithms.planner import PlanningProblem, plan
from algorithms.scenario import load_scenario

SCENARIOS = ["wall_backout", "islands_current", "narrow_passage", "channel_turn"]


def main() -> None:
    print(f"{'scenario':16s} {'iter':>5s} {'wall s':>7s} {'ms/iter':>8s} | time-only "
          f"{'iter':>5s} {'wall s':>7s} {'ms/iter':>8s} | robust/time-only wall")
    for name in SCENARIOS:
        problem = PlanningProblem.from_scenario(load_scenario(f"scenarios/{name}.toml"))
        r = plan(problem)
        t = plan(problem, time_only=True)
        print(f"{name:16s} {r.iterations:5d} {r.wall_time_s:7.3f} "
              f"{1e3 * r.wall_time_s / r.iterations:8.1f} | {'':9s} {t.iterations:5d} "
              f"{t.wall_time_s:7.3f} {1e3 * t.wall_time_s / t.iterations:8.1f} | "
              f"{r.wall_time_s / t.wall_time_s:6.1f}x   {format_plan(r.plan)}")


if __name__ == "__main__":
    main()
