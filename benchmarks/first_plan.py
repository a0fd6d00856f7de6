"""The first plan on a fresh machine: compiling the planner's numba kernels (issue 19).

Runs ``usv plan``'s two steps (``planner.warm_up``, then ``planner.plan`` on a scenario) in
a subprocess with an empty NUMBA_CACHE_DIR (a fresh install: every kernel compiled and
written to the cache), then again in a second subprocess on the cache the first one wrote
(every later start: the kernels loaded). Prints per run the import, warm-up and search
times (wall; the warm-up's CPU time too, which a shared machine's load does not inflate),
the ratio of the cold warm-up to the warm one, and for the cold run each kernel's
own compile time (its callees' left out, from numba's ``numba:compile`` events):

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/first_plan.py [--scenario NAME]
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


def _child(scenario: str) -> None:
    """One process: import, warm up, plan; print a JSON line of the times."""
    from numba.core import event

    spans: dict[str, float] = {}
    counts: dict[str, int] = {}
    stack: list[list] = []

    class Exclusive(event.Listener):
        """Each compilation's time less its nested (callee) compilations'."""

        def on_start(self, ev: event.Event) -> None:
            name = ev.data["dispatcher"].py_func.__qualname__
            counts[name] = counts.get(name, 0) + 1
            stack.append([name, time.process_time(), 0.0])

        def on_end(self, ev: event.Event) -> None:
            name, t0, inner = stack.pop()
            total = time.process_time() - t0
            spans[name] = spans.get(name, 0.0) + total - inner
            if stack:
                stack[-1][2] += total

    event.register("numba:compile", Exclusive())
    t0 = time.perf_counter()
    from algorithms.planner import PlanningProblem, plan, warm_up
    from algorithms.scenario import load_scenario

    t_import = time.perf_counter() - t0
    cpu0 = time.process_time()
    t_warm = warm_up()
    cpu_warm = time.process_time() - cpu0
    problem = PlanningProblem.from_scenario(load_scenario(ROOT / "scenarios" / f"{scenario}.toml"))
    result = plan(problem)
    print(json.dumps({"import": t_import, "warm_up": t_warm, "search": result.wall_time_s,
                      "iterations": result.iterations, "cpu_warm_up": cpu_warm,
                      "compiled": spans, "signatures": counts}))


def _run(cache: str, scenario: str) -> dict:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache, "OPENBLAS_NUM_THREADS": "1",
           "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, __file__, "--child", scenario], env=env, cwd=ROOT,
                         check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    """Cold run, warm run, and the per-kernel table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="eccbaw")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        _child(args.child)
        return
    with tempfile.TemporaryDirectory(prefix="numba-cache-") as cache:
        cold = _run(cache, args.scenario)
        warm = _run(cache, args.scenario)
    for label, r in (("empty cache", cold), ("cache written", warm)):
        print(f"{label:>13}: import {r['import']:.2f} s, warm-up (compile/load) "
              f"{r['warm_up']:.2f} s ({r['cpu_warm_up']:.2f} s CPU), search "
              f"{r['search']:.2f} s ({r['iterations']} "
              f"iterations), {len(r['compiled'])} kernels compiled")
    print(f"first plan: {cold['import'] + cold['warm_up']:.2f} s before the search; "
          f"warm-up cold/warm ratio {cold['warm_up'] / max(warm['warm_up'], 1e-9):.0f}x")
    print("own compile CPU time per kernel (callees excluded; x signatures), empty cache:")
    for name, t in sorted(cold["compiled"].items(), key=lambda kv: -kv[1]):
        print(f"  {t:6.2f} s  {name} x{cold['signatures'][name]}")
    print(f"  {sum(cold['compiled'].values()):6.2f} s  total")


if __name__ == "__main__":
    main()
