"""Speed of the convergence prediction inside the planner's loop (issue 14).

One 5-s leg (the forward turn 'a' after a straight 'b' of the Figure 4-8 scenario, three free
parameters a11, a33, b3, data at 1 Hz): the convergence prediction (``advance_leg`` from the
parent's state, and the parameter covariance at the leg's end) against the same leg's
existing error-and-gate prediction (``collision.leg_with_gates``, Algorithm 7), both timed in
this process, fastest of several repeats. Target: the ratio at most 25%.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/convergence_speed.py [--repeat 7]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from algorithms.collision import leg_with_gates, optimal_sample_time
from algorithms.control import design_controller
from algorithms.convergence import advance_leg, learning_problem, parameter_covariance, start
from algorithms.error_stats import maneuver_dynamics
from algorithms.learning import free_mask
from algorithms.maneuvers import Maneuver
from algorithms.obstacles import Footprint, ObstacleMap
from algorithms.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]


def fastest(fn, loops: int, repeat: int) -> float:
    """CPU seconds per call (this process only: the machine is shared), the fastest of
    ``repeat`` runs of ``loops`` calls."""
    best = np.inf
    for _ in range(repeat):
        t0 = time.process_time()
        for _ in range(loops):
            fn()
        best = min(best, (time.process_time() - t0) / loops)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--loops", type=int, default=200)
    args = parser.parse_args()
    sc = load_scenario(ROOT / "scenarios" / "fig48_ebbbawaw.toml")
    vessel, trims = sc.vessel, sc.trims()
    ctrl = {x: design_controller(vessel, trims[x].nu, True) for x in "ab"}
    dyn = {x: maneuver_dynamics(vessel, ctrl[x], vessel.W_nu) for x in "ab"}
    b = Maneuver("b", trims["b"].nu, trims["b"].tau, 5.0, np.zeros(3))
    a = Maneuver("a", trims["a"].nu, trims["a"].tau, 5.0, b.end)
    obstacles, footprint = ObstacleMap(sc.obstacles), Footprint()
    dt_obs = optimal_sample_time(dyn["b"].A0, dyn["b"].W)
    f_global = np.zeros(2)
    problem = learning_problem(vessel, free_mask(["a11", "a33", "b3"]),
                               np.diag([0.01, 1.0, 0.0016]), 1.0)

    def gates(m, prev_nu, mean, cov, t):
        return leg_with_gates(m, dyn[m.letter], prev_nu, mean, cov, start_time=t,
                              dt_obs=dt_obs, obstacles=obstacles, footprint=footprint,
                              f_global=f_global)[0]

    first = gates(b, trims["b"].nu, np.zeros(6), np.zeros((6, 6)), 0.0)
    state = advance_leg(start(problem), problem, b, ctrl["b"], dyn["b"], first.tau, first.mean,
                        first.cov).end
    leg = gates(a, b.nu_r, first.end_mean, first.end_cov, 5.0)

    def error_and_gates() -> None:
        gates(a, b.nu_r, first.end_mean, first.end_cov, 5.0)

    def convergence() -> None:
        end = advance_leg(state, problem, a, ctrl["a"], dyn["a"], leg.tau, leg.mean, leg.cov).end
        parameter_covariance(end, problem)

    error_and_gates(), convergence()  # warm caches and compiled code
    t_gates = fastest(error_and_gates, args.loops, args.repeat)
    t_conv = fastest(convergence, args.loops, args.repeat)
    print(f"5-s leg 'a', 3 free parameters, data at 1 Hz ({len(leg.tau)} error samples)")
    print(f"error + gate prediction (leg_with_gates): {1e6 * t_gates:8.1f} us")
    print(f"convergence prediction (advance_leg + P): {1e6 * t_conv:8.1f} us")
    print(f"ratio {t_conv / t_gates:.1%} (target <= 25%)")


if __name__ == "__main__":
    main()
