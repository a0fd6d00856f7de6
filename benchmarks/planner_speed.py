"""Planner speed per scenario: iterations, wall time, ms per iteration, and the time-only
planner's time in the same run (issue 3; thesis 19-47 ms per iteration in 2009 Java).

The robust planner runs twice: with its own leg prediction (``PLANNER_LINEARIZE``, the
covariance through each trim's cached propagators) and with ``predict``'s default
``linearize="mean"`` (one matrix exponential per 0.5 s step where the mean is large), so
the ratio of the two is measured in one run.

``--baseline REV`` also runs the same scenarios on the ``algorithms`` package of git
revision REV (extracted to a temporary directory, run in a subprocess) and says whether
each chosen plan and its Phit are unchanged, so a speed-up is measured before and after
in one run. ``--repeat N`` plans each scenario N times and keeps the fastest, for a
shared, noisy machine:

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/planner_speed.py [--baseline REV] \
        [--repeat N]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ["wall_backout", "islands_current", "narrow_passage", "channel_turn"]
MODES = ("robust", "mean", "time_only")


def measure(repeat: int = 1) -> list[dict]:
    """Each scenario's robust, robust (linearize="mean") and time-only runs, the fastest of
    ``repeat``, on the ``algorithms`` package first on sys.path and the scenarios of the
    working directory."""
    from algorithms.plan_io import format_plan
    from algorithms.planner import PlanningProblem, PlanResult, plan
    from algorithms.scenario import load_scenario

    def fastest(problem: PlanningProblem, time_only: bool = False) -> PlanResult:
        return min((plan(problem, time_only=time_only) for _ in range(repeat)),
                   key=lambda r: r.wall_time_s)

    rows = []
    for name in SCENARIOS:
        sc = load_scenario(f"scenarios/{name}.toml")
        runs = {
            "robust": fastest(PlanningProblem.from_scenario(sc)),
            "mean": fastest(PlanningProblem.from_scenario(sc, linearize="mean")),
            "time_only": fastest(PlanningProblem.from_scenario(sc), time_only=True),
        }
        rows.append({"scenario": name, **{
            mode: {"iterations": r.iterations, "wall_s": r.wall_time_s,
                   "plan": format_plan(r.plan), "p_hit": r.p_hit}
            for mode, r in runs.items()}})
    return rows


def baseline(rev: str, repeat: int) -> list[dict]:
    """``measure(repeat)`` on the algorithms package and scenarios of git revision rev."""
    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "algorithms",
                                  "scenarios"], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--json",
                              "--repeat", str(repeat)],
                             cwd=tmp, env={**os.environ, "PYTHONPATH": tmp}, check=True,
                             capture_output=True, text=True).stdout
    return json.loads(out)


def _cols(r: dict) -> str:
    return f"{r['iterations']:5d} {r['wall_s']:7.3f} {1e3 * r['wall_s'] / r['iterations']:7.2f}"


def print_table(rows: list[dict], title: str) -> None:
    from algorithms.planner import PLANNER_LINEARIZE

    print(title)
    print(f"{'':16s} {'robust (' + PLANNER_LINEARIZE + ')':>21s} | {'robust (mean)':>21s} | "
          f"{'':7s} | {'time-only':>21s} |")
    print(f"{'scenario':16s} {'iter':>5s} {'wall s':>7s} {'ms/it':>7s} | {'iter':>5s} "
          f"{'wall s':>7s} {'ms/it':>7s} | {'speedup':>7s} | {'iter':>5s} {'wall s':>7s} "
          f"{'ms/it':>7s} | robust plan")
    for row in rows:
        r, m, t = (row[mode] for mode in MODES)
        print(f"{row['scenario']:16s} {_cols(r)} | {_cols(m)} | "
              f"{m['wall_s'] / r['wall_s']:6.1f}x | {_cols(t)} | {r['plan']}"
              + ("" if m["plan"] == r["plan"] else f" (mean: {m['plan']})"))


def compare(new: list[dict], old: list[dict], rev: str) -> None:
    """Per scenario and mode: speed-up over rev, and whether plan and Phit are unchanged."""
    print(f"against {rev}: speed-up of the wall time; plan unchanged; relative change of Phit")
    for a, b in zip(new, old, strict=True):
        cells = []
        for mode in MODES:
            x, y = a[mode], b[mode]
            dp = abs(x["p_hit"] - y["p_hit"]) / max(abs(y["p_hit"]), 1e-300)
            cells.append(f"{mode} {y['wall_s'] / x['wall_s']:4.1f}x "
                         f"{'same' if x['plan'] == y['plan'] else 'CHANGED'} {dp:.0e}")
        print(f"{a['scenario']:16s} " + " | ".join(cells))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", metavar="REV",
                        help="also run git revision REV's planner and compare")
    parser.add_argument("--repeat", type=int, default=1, metavar="N",
                        help="plan each scenario N times and keep the fastest")
    parser.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.json:
        json.dump(measure(args.repeat), sys.stdout)
        return
    old = baseline(args.baseline, args.repeat) if args.baseline else None
    new = measure(args.repeat)
    print_table(new, "this tree")
    if old is not None:
        print()
        print_table(old, f"baseline {args.baseline}")
        print()
        compare(new, old, args.baseline)


if __name__ == "__main__":
    main()
