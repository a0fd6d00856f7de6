"""Planner speed per scenario: iterations, wall time, ms per iteration, and the time-only
planner's time in the same run (issue 3; thesis 19-47 ms per iteration in 2009 Java).

The first plan of a process also loads the compiled leg kernel (numba's cache, or a
compilation when there is none); that one-off cost is printed on its own line and kept
out of the scenario times.

``--baseline REV`` also runs the same scenarios on the ``algorithms`` package of git
revision REV (extracted to a temporary directory, run in a subprocess) and says whether
each chosen plan and its Phit are unchanged, so a speed-up is measured before and after
in one run. ``--repeat N`` plans each scenario N times and keeps the fastest, for a
shared, noisy machine; ``--stress`` adds islands_narrow_gap:

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/planner_speed.py [--baseline REV] \
        [--repeat N] [--stress]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ["wall_backout", "islands_current", "narrow_passage", "channel_turn"]
STRESS = ["islands_narrow_gap"]
"""Beyond issue 3's four: a search the time-only heuristic cannot direct (about 900
iterations)."""
MODES = ("robust", "time_only")


def measure(repeat: int = 1, names: list[str] = SCENARIOS) -> list[dict]:
    """Each scenario's robust and time-only runs, the fastest of ``repeat``, on the
    ``algorithms`` package first on sys.path and the scenarios of the working directory;
    the first row is the warm-up plan that loads the compiled code."""
    from algorithms.plan_io import format_plan
    from algorithms.planner import PlanningProblem, PlanResult, plan
    from algorithms.scenario import load_scenario

    def fastest(problem: PlanningProblem, time_only: bool = False) -> PlanResult:
        return min((plan(problem, time_only=time_only) for _ in range(repeat)),
                   key=lambda r: r.wall_time_s)

    t0 = time.perf_counter()
    plan(PlanningProblem.from_scenario(load_scenario("scenarios/eccbaw.toml")))
    rows = [{"scenario": "warm-up", "wall_s": time.perf_counter() - t0}]
    for name in names:
        sc = load_scenario(f"scenarios/{name}.toml")
        runs = {
            "robust": fastest(PlanningProblem.from_scenario(sc)),
            "time_only": fastest(PlanningProblem.from_scenario(sc), time_only=True),
        }
        rows.append({"scenario": name, **{
            mode: {"iterations": r.iterations, "wall_s": r.wall_time_s,
                   "plan": format_plan(r.plan), "p_hit": r.p_hit}
            for mode, r in runs.items()}})
    return rows


def baseline(rev: str, repeat: int, names: list[str]) -> list[dict]:
    """``measure(repeat, names)`` on the algorithms package and scenarios of git revision
    rev."""
    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "algorithms",
                                  "scenarios"], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--json",
                              "--repeat", str(repeat), *names],
                             cwd=tmp, env={**os.environ, "PYTHONPATH": tmp}, check=True,
                             capture_output=True, text=True).stdout
    return json.loads(out)


def _cols(r: dict) -> str:
    return f"{r['iterations']:5d} {r['wall_s']:7.3f} {1e3 * r['wall_s'] / r['iterations']:7.2f}"


def print_table(rows: list[dict], title: str) -> None:
    warm, *rows = rows
    print(f"{title} (first plan of the process, loading the compiled code: "
          f"{warm['wall_s']:.2f} s)")
    print(f"{'':16s} {'robust':>21s} | {'time-only':>21s} |")
    print(f"{'scenario':16s} {'iter':>5s} {'wall s':>7s} {'ms/it':>7s} | {'iter':>5s} "
          f"{'wall s':>7s} {'ms/it':>7s} | robust plan")
    for row in rows:
        r, t = (row[mode] for mode in MODES)
        print(f"{row['scenario']:16s} {_cols(r)} | {_cols(t)} | {r['plan']}")


def compare(new: list[dict], old: list[dict], rev: str) -> None:
    """Per scenario and mode: speed-up over rev, and whether plan and Phit are unchanged."""
    print(f"against {rev}: speed-up of the wall time; plan unchanged; relative change of Phit")
    for a, b in zip(new[1:], old[1:], strict=True):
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
    parser.add_argument("--stress", action="store_true",
                        help=f"also plan the stress case(s) {', '.join(STRESS)}")
    parser.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("names", nargs="*", help=argparse.SUPPRESS)
    args = parser.parse_args()
    names = args.names or SCENARIOS + (STRESS if args.stress else [])
    if args.json:
        json.dump(measure(args.repeat, names), sys.stdout)
        return
    old = baseline(args.baseline, args.repeat, names) if args.baseline else None
    new = measure(args.repeat, names)
    print_table(new, "this tree")
    if old is not None:
        print()
        print_table(old, f"baseline {args.baseline}")
        print()
        compare(new, old, args.baseline)


if __name__ == "__main__":
    main()
