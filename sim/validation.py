"""Prediction against Monte Carlo: the comparison every error-statistics claim rests on."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from algorithms.error_stats import ALONG, CROSS, HEADING, ErrorPrediction
from algorithms.maneuvers import Plan
from sim.montecarlo import MonteCarloResult

COMPONENTS = {"along": ALONG, "cross": CROSS, "heading": HEADING}


@dataclass(frozen=True)
class Agreement:
    """Worst disagreement of one error component over the compared samples."""

    component: str
    samples: int
    worst_std_ratio: float
    worst_mean_gap: float
    at_time_std: float
    at_time_mean: float


def compare(
    plan: Plan,
    pred: ErrorPrediction,
    mc: MonteCarloResult,
    component: str,
    *,
    floor: float,
    end_margin: float = 0.25,
) -> Agreement:
    """Worst |sd_pred / sd_mc - 1| and worst |mean_pred - mean_mc| / sd_mc of a component.

    Samples count where the Monte Carlo standard deviation is above ``floor`` (near-zero
    spreads, such as right after a termination criterion zeroes a component, have no
    meaningful ratio) and not within ``end_margin`` seconds before a maneuver's planned end,
    where runs that switched early are compared against the next maneuver.
    """
    i = COMPONENTS[component]
    sd_mc = mc.std()[:, i]
    mean_mc = mc.mean()[:, i]
    sd_p = pred.std(i)
    T = np.array([m.duration for m in plan.maneuvers])[pred.maneuver]
    near_end = (pred.tau > T - end_margin) & (pred.tau < T)
    use = (sd_mc > floor) & ~near_end & np.isfinite(sd_mc)
    if not use.any():
        return Agreement(component, 0, 0.0, 0.0, float("nan"), float("nan"))
    std_ratio = np.abs(sd_p[use] / sd_mc[use] - 1.0)
    mean_gap = np.abs(pred.mean[use, i] - mean_mc[use]) / sd_mc[use]
    t = pred.t[use]
    return Agreement(
        component,
        int(use.sum()),
        float(std_ratio.max()),
        float(mean_gap.max()),
        float(t[np.argmax(std_ratio)]),
        float(t[np.argmax(mean_gap)]),
    )
