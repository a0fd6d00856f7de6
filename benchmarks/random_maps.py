"""The planner on seeded random harbour-like maps nobody tuned it for (issue 19).

Plans each map of ``sim.harbour_maps`` robust and time-only and prints per map the
iterations, wall time and cost (and the robust plan's bound, above 1 when it may be off),
then p50/p95/max of time and iterations. Each robust plan's cost is compared with the
exact Algorithm 8 search's (dominance pruning off, the time-only heuristic, no
suboptimality allowed) where that finishes within ``--exact-budget`` seconds:

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/random_maps.py --maps 50 --seed S \
        [--exact-budget 30] [--today] [--json OUT] [--against OLD.json]

``--today`` also plans each map with the search before issue 19 (Algorithm 8's f with
dominance pruning, no suboptimality), in the same process: the speed-up at equal load.

``--json OUT`` saves the rows; ``--against OLD.json`` prints a saved run's times beside
this one's (a baseline of another revision, measured earlier: say so when quoting the
ratio, the machine's load differs) and takes its exact costs instead of searching again
when it has them (the exact search does not depend on the revision's search changes).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import numpy as np

from algorithms.plan_io import format_plan
from algorithms.planner import NoPlanError, PlanningProblem, Termination, plan
from sim.harbour_maps import current, harbour_maps

TODAY = {"risk_bound": False, "suboptimality": 0.0}
EXACT_BUDGET_NOTE = "2,000 iterations (returning its best plan so far)"
"""The search before issue 19 (Algorithm 8's f, dominance pruning), for ``--today``."""
EXACT = {"dominance_pruning": False, "risk_bound": False, "suboptimality": 0.0,
         "max_iterations": 10**7}
"""Algorithm 8 as written: every node kept, the time-only heuristic, the least cost (the
options this revision's PlanningProblem has)."""


def _run(problem: PlanningProblem, time_only: bool = False,
         termination: Termination | None = None) -> dict:
    t0 = time.perf_counter()
    try:
        r = plan(problem, time_only=time_only, termination=termination)
    except NoPlanError as exc:
        return {"error": exc.reason, "wall_s": time.perf_counter() - t0, "iterations": 0}
    return {"iterations": r.iterations, "wall_s": r.wall_time_s, "cost": r.cost,
            "p_hit": r.p_hit, "bound": r.bound, "plan": format_plan(r.plan)}


def measure(seed: int, count: int, exact_budget: float, exact_known: dict,
            today: bool = False) -> list[dict]:
    """One row per map: robust, time-only and (unless known or budget 0) exact runs, and
    with ``today`` the search before issue 19 in the same process."""
    fields = {f.name for f in dataclasses.fields(PlanningProblem)}
    exact = {k: v for k, v in EXACT.items() if k in fields}
    plan(PlanningProblem.from_scenario(harbour_maps(seed, 1)[0]), time_only=True)  # load
    rows = []
    for k, sc in enumerate(harbour_maps(seed, count)):
        problem = PlanningProblem.from_scenario(sc)
        row = {"map": k, "obstacles": len(sc.obstacles), "current": current(sc) != (0.0, 0.0),
               "robust": _run(problem), "time_only": _run(problem, time_only=True)}
        if today:
            row["today"] = _run(dataclasses.replace(problem, **TODAY))
        if str(k) in exact_known:
            row["exact"] = exact_known[str(k)]
        elif exact_budget > 0:
            ex = _run(dataclasses.replace(problem, **exact),
                      termination=Termination(budget_s=exact_budget))
            ex["finished"] = "cost" in ex and ex["bound"] == 1.0
            row["exact"] = ex
        rows.append(row)
        print(_line(row), file=sys.stderr, flush=True)
    return rows


def _cell(r: dict) -> str:
    if "error" in r:
        return f"{'no plan':>7s} {r['wall_s']:6.2f} {r['error']:>8.8s}"
    return f"{r['iterations']:7d} {r['wall_s']:6.2f} {r['cost']:8.2f}"


def _line(row: dict) -> str:
    r, ex = row["robust"], row.get("exact")
    rel = ""
    if ex and ex.get("finished") and "cost" in r:
        rel = f"{100 * (r['cost'] / ex['cost'] - 1):+6.2f}%"
    elif ex:
        rel = "  (exact unfinished)"
    bound = f" {r['bound']:5.3f}" if "bound" in r else " " * 6
    return (f"{row['map']:3d} {row['obstacles']:2d} {'c' if row['current'] else ' '} | "
            f"{_cell(r)}{bound} | {_cell(row['time_only'])} | "
            + (f"{_cell(ex)} {rel}" if ex else "") )


def _quantiles(values: list[float]) -> str:
    p50, p95 = np.percentile(values, [50, 95])
    return f"p50 {p50:8.3f}  p95 {p95:8.3f}  max {max(values):8.3f}"


def summary(rows: list[dict], title: str) -> None:
    print(f"{title}: {len(rows)} maps")
    bounds = [row["robust"]["bound"] for row in rows if "bound" in row["robust"]]
    if bounds:
        print(f"  robust bound: {_quantiles(bounds)}")
    for mode in ("robust", "time_only"):
        runs = [row[mode] for row in rows]
        print(f"  {mode:9s} time (s)    {_quantiles([r['wall_s'] for r in runs])}")
        print(f"  {mode:9s} iterations {_quantiles([r['iterations'] for r in runs])}")
        failed = [row["map"] for row, r in zip(rows, runs, strict=True) if "error" in r]
        print(f"  {mode:9s} no plan on maps {failed or 'none'}")
    pairs = [(row["robust"], row["exact"]) for row in rows
             if row.get("exact", {}).get("finished") and "cost" in row["robust"]]
    if pairs:
        rel = [r["cost"] / ex["cost"] - 1 for r, ex in pairs]
        print(f"  robust cost over the exact search's, {len(pairs)} maps where it finished: "
              f"max {100 * max(rel):+.2f}%, mean {100 * np.mean(rel):+.2f}%, "
              f"{sum(abs(x) < 1e-9 for x in rel)} equal")
    unfinished = [row["map"] for row in rows if not row.get("exact", {}).get("finished")]
    print(f"  exact search unfinished on maps {unfinished or 'none'}")
    if all("today" in row for row in rows):
        runs = [row["today"] for row in rows]
        print(f"  before #19  time (s)    {_quantiles([r['wall_s'] for r in runs])}")
        print(f"  before #19  iterations {_quantiles([r['iterations'] for r in runs])}")
        new_t, old_t = ([row[m]["wall_s"] for row in rows] for m in ("robust", "today"))
        print(f"  robust speed-up over the search before #19 in this run: p95 "
              f"{np.percentile(old_t, 95) / np.percentile(new_t, 95):.1f}x, max "
              f"{max(old_t) / max(new_t):.1f}x, total {sum(old_t) / sum(new_t):.1f}x; the "
              f"search before #19 spent its {EXACT_BUDGET_NOTE} on "
              f"{sum(r.get('bound', 1.0) > 1.0 for r in runs)} maps")
        rel = [row["robust"]["cost"] / row["today"]["cost"] - 1 for row in rows
               if "cost" in row["robust"] and "cost" in row["today"]]
        print(f"  robust cost over the search before #19: max {100 * max(rel):+.2f}%, "
              f"min {100 * min(rel):+.2f}%")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maps", type=int, default=50)
    parser.add_argument("--seed", type=int, default=19)
    parser.add_argument("--exact-budget", type=float, default=30.0, metavar="S",
                        help="seconds the exact search may take per map (0: skip it)")
    parser.add_argument("--today", action="store_true",
                        help="also plan with the search before issue 19, in the same run")
    parser.add_argument("--json", metavar="OUT", help="save the rows to OUT")
    parser.add_argument("--against", metavar="OLD", help="a saved run to compare with")
    args = parser.parse_args()
    old = None
    if args.against:
        with open(args.against) as f:
            old = json.load(f)
        if (old["seed"], len(old["rows"])) != (args.seed, args.maps):
            parser.error(f"--against {args.against}: seed {old['seed']} with "
                         f"{len(old['rows'])} maps, not seed {args.seed} with {args.maps}")
    known = {str(row["map"]): row["exact"] for row in old["rows"]
             if "exact" in row} if old else {}
    t0 = time.perf_counter()
    rows = measure(args.seed, args.maps, args.exact_budget, known, args.today)
    print(f"seed {args.seed}, {args.maps} maps, {time.perf_counter() - t0:.0f} s in all")
    print("map obs c |    iter wall s     cost bound |    iter wall s     cost |    "
          "iter wall s     cost exact (robust cost vs exact)")
    print("  (robust | time-only | exact Algorithm 8)")
    for row in rows:
        print(_line(row))
    summary(rows, "this tree")
    if old is not None:
        summary(old["rows"], f"saved run {args.against}")
        new_t = [row["robust"]["wall_s"] for row in rows]
        old_t = [row["robust"]["wall_s"] for row in old["rows"]]
        p95 = np.percentile(old_t, 95) / np.percentile(new_t, 95)
        print(f"  robust speed-up over the saved run: p95 {p95:.1f}x, "
              f"max {max(old_t) / max(new_t):.1f}x, total {sum(old_t) / sum(new_t):.1f}x")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"seed": args.seed, "rows": rows}, f)


if __name__ == "__main__":
    main()
