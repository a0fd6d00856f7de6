"""Planner speed per scenario: iterations, wall time, ms per iteration, and the time-only
planner's time in the same run (issue 3; thesis 19-47 ms per iteration in 2009 Java).

The robust planner runs twice: with its own leg prediction (``PLANNER_LINEARIZE``, the
covariance through each trim's cached propagators) and with ``predict``'s default
``linearize="mean"`` (one matrix exponential per 0.5 s step where the mean is large), so
the ratio of the two is measured in one run.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/planner_speed.py
"""

from __future__ import annotations

from algorithms.plan_io import format_plan
from algorithms.planner import PLANNER_LINEARIZE, PlanningProblem, plan
from algorithms.scenario import load_scenario

SCENARIOS = ["wall_backout", "islands_current", "narrow_passage", "channel_turn"]


def _cols(r) -> str:
    return f"{r.iterations:5d} {r.wall_time_s:7.3f} {1e3 * r.wall_time_s / r.iterations:7.1f}"


def main() -> None:
    print(f"{'':16s} {'robust (' + PLANNER_LINEARIZE + ')':>21s} | {'robust (mean)':>21s} | "
          f"{'':7s} | {'time-only':>21s} |")
    print(f"{'scenario':16s} {'iter':>5s} {'wall s':>7s} {'ms/it':>7s} | {'iter':>5s} "
          f"{'wall s':>7s} {'ms/it':>7s} | {'speedup':>7s} | {'iter':>5s} {'wall s':>7s} "
          f"{'ms/it':>7s} | robust plan")
    for name in SCENARIOS:
        sc = load_scenario(f"scenarios/{name}.toml")
        r = plan(PlanningProblem.from_scenario(sc))
        m = plan(PlanningProblem.from_scenario(sc, linearize="mean"))
        t = plan(PlanningProblem.from_scenario(sc), time_only=True)
        print(f"{name:16s} {_cols(r)} | {_cols(m)} | {m.wall_time_s / r.wall_time_s:6.1f}x | "
              f"{_cols(t)} | {format_plan(r.plan)}"
              + ("" if format_plan(m.plan) == format_plan(r.plan)
                 else f" (mean: {format_plan(m.plan)})"))


if __name__ == "__main__":
    main()
