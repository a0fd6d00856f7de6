"""Monte Carlo of the learner on the SITL plant: are the estimates unbiased and is the
reported covariance W R^-1 (4.33)-(4.34) the spread seen across runs?

One plan with a fixed reference and fixed controllers (designed on the vessel file's
model), many runs of the true plant, each with its own process noise, acceleration
measurement noise and a priori draw beta0 ~ N(beta_true, P0). Each run learns after every
maneuver (``algorithms.learning.batch_update``; the guard is left out so that no run's
data are dropped from the statistics). Reported: the mean error against its standard
error, and the empirical variance against the mean reported variance, for every free
parameter; "excited" marks the parameters whose posterior variance is below half the
a priori one, the ones the data rather than the prior determine.

    .venv/bin/python benchmarks/learning_montecarlo.py [--runs 2000] [--drag]

Without ``--drag`` the plant's quadratic drag is off, so the linear model (4.2) is the
true structure and any bias is the learner's; with it, the bias is the linear model's
structure error on this plan.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, replace

import numpy as np

from algorithms.error_stats import plan_controllers
from algorithms.learning import a_priori, batch_update, free_mask
from algorithms.maneuvers import build_plan, trim_library
from algorithms.model import PARAM_INDEX, PARAM_NAMES, PlantTerms, load_vessel
from algorithms.plan_io import parse_plan
from tools.learning_runs import sitl_learning_runs
from tools.progress import status

PLAN = "ecaabaw"
START, GOAL = np.zeros(3), (6.0, -1.0)
NOISE_SCALE = 0.1
"""Process noise intensity W_nu x 0.1 (the scenarios' calmer water)."""
SENSOR_SCALE = 0.01
"""W_s of (A.4) x 0.01: yaw 1.1e-3 (rad/s^2)^2 per 1 Hz sample, the size Table 5.2's
mission-1 variance reduction implies; with A.4's full W_s one plan barely moves any
parameter off its prior."""
PRIOR_SD = {
    "a11": 0.02, "b1": 0.02, "a22": 0.05, "a23": 0.05, "b2": 0.01,
    "a32": 0.05, "a33": 0.05, "b3": 0.03, "fU": 0.002, "fV": 0.002,
}
"""A priori standard deviations: about half of each parameter, mean force 2e-3."""


@dataclass(frozen=True)
class LearningMonteCarlo:
    """Final estimates (runs, 10), reported covariances (runs, 10, 10) and the truth."""

    truth: np.ndarray
    estimates: np.ndarray
    covariances: np.ndarray
    prior_var: np.ndarray
    free: np.ndarray
    wall_time_s: float

    def mean_error(self) -> np.ndarray:
        """Mean of beta_hat - beta over the runs."""
        return np.mean(self.estimates - self.truth, axis=0)

    def standard_error(self) -> np.ndarray:
        """Standard error of that mean."""
        return np.std(self.estimates, axis=0, ddof=1) / np.sqrt(len(self.estimates))

    def empirical_var(self) -> np.ndarray:
        """Variance of the estimates across runs."""
        return np.var(self.estimates, axis=0, ddof=1)

    def reported_var(self) -> np.ndarray:
        """Mean over runs of the variances the learner reported."""
        return np.mean(np.diagonal(self.covariances, axis1=1, axis2=2), axis=0)

    def excited(self) -> np.ndarray:
        """Free parameters whose reported variance is under half the a priori variance."""
        return self.free & (self.reported_var() < 0.5 * self.prior_var)


def learning_montecarlo(
    runs: int, *, seed: int = 1, drag: bool = False, prior_sd: dict[str, float] = PRIOR_SD
) -> LearningMonteCarlo:
    """Run the plan ``runs`` times and learn every run from its own a priori draw."""
    start = time.perf_counter()
    vessel = load_vessel("icebreaker").with_noise_scale(NOISE_SCALE)
    vessel = replace(vessel, W_s=vessel.W_s * SENSOR_SCALE)
    if not drag:
        vessel = replace(vessel, plant=PlantTerms())
    start_letter, items = parse_plan(PLAN)
    plan = build_plan(items, START, trim_library(vessel, 0.15, np.deg2rad(9.0)),
                      trim_duration=5.0, goal=GOAL, start_letter=start_letter)
    with status(f"{runs} learning runs on the plant"):
        data = sitl_learning_runs(plan, plan_controllers(vessel, plan), vessel, vessel.W_s,
                                  runs=runs, rate_hz=1.0, seed=seed)
    free = free_mask(list(prior_sd))
    sd = np.zeros(len(PARAM_NAMES))
    for name, value in prior_sd.items():
        sd[PARAM_INDEX[name]] = value
    P0 = np.diag(sd**2)
    rng = np.random.default_rng(seed + 1)
    estimates, covariances = np.empty((runs, 10)), np.empty((runs, 10, 10))
    for r in range(runs):
        est = a_priori(vessel.beta + rng.standard_normal(10) * sd, P0, free)
        for maneuver in data[r]:
            est = batch_update(est, maneuver, vessel.W_nu, vessel.W_s)
        estimates[r], covariances[r] = est.beta, est.cov
    return LearningMonteCarlo(vessel.beta, estimates, covariances, sd**2, free,
                              time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--drag", action="store_true", help="keep the plant's quadratic drag")
    args = parser.parse_args()
    mc = learning_montecarlo(args.runs, seed=args.seed, drag=args.drag)
    print(f"plan {PLAN}, {args.runs} runs, plant drag {'on' if args.drag else 'off'}, "
          f"noise x{NOISE_SCALE}, W_s x{SENSOR_SCALE}, {mc.wall_time_s:.1f} s")
    print(f"{'param':<6}{'truth':>10}{'mean err':>11}{'std err':>10}{'z':>7}"
          f"{'sd prior':>10}{'sd emp':>10}{'sd rep':>10}{'var ratio':>10}  excited")
    err, se = mc.mean_error(), mc.standard_error()
    emp, rep = mc.empirical_var(), mc.reported_var()
    for i, name in enumerate(PARAM_NAMES):
        if not mc.free[i]:
            continue
        print(f"{name:<6}{mc.truth[i]:>10.4g}{err[i]:>11.2e}{se[i]:>10.2e}{err[i] / se[i]:>7.2f}"
              f"{np.sqrt(mc.prior_var[i]):>10.3g}{np.sqrt(emp[i]):>10.3g}{np.sqrt(rep[i]):>10.3g}"
              f"{emp[i] / rep[i]:>10.3f}  {'yes' if mc.excited()[i] else 'no'}")


if __name__ == "__main__":
    main()
