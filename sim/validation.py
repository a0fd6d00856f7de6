"""Prediction against Monte Carlo: the comparison every error-statistics claim rests on."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from algorithms.error_stats import ALONG, CROSS, HEADING, ErrorPrediction
from algorithms.maneuvers import Plan
from sim.montecarlo import MonteCarloResult

COMPONENTS = {"along": ALONG, "cross": CROSS, "heading": HEADING}


@dataclass(frozen=True)
class Agreement:
    """Worst disagreement of one error component over the compared samples."""

    component: str
    samples: int
    excluded: int
    worst_std_ratio: float
    worst_mean_gap: float
    at_time_std: float
    at_time_mean: float
    at_switches: int = 0
    """Samples where a termination criterion holds the component at zero (``at_switch``),
    left out of the ratios."""
    switch_sd_mc: float = 0.0
    """The Monte Carlo's largest sd of the component at those samples: the executor meets
    the criterion to within one plant step."""


def compare(
    pred: ErrorPrediction,
    mc: MonteCarloResult,
    component: str,
    *,
    floor: float,
    max_missing: float = 0.01,
    keep: np.ndarray | None = None,
) -> Agreement:
    """Worst |sd_pred / sd_mc - 1| and worst |mean_pred - mean_mc| / sd_mc of a component.

    Samples count where the Monte Carlo standard deviation is above ``floor`` (near-zero
    spreads have no meaningful ratio), where at most ``max_missing`` of the runs are
    missing (near a maneuver's end the runs that have already switched are not in the
    sample, and the rest are a biased subset) and where no termination criterion holds
    the component at zero (``at_switch``: counted apart, with the Monte Carlo's sd
    there). ``keep`` (bool per sample) restricts them further.
    """
    i = COMPONENTS[component]
    sd_mc = mc.std()[:, i]
    mean_mc = mc.mean()[:, i]
    sd_p = pred.std(i)
    missing = np.mean(np.isnan(mc.e0[:, :, i]), axis=0)
    switch = at_switch(pred)[:, i]
    use = (sd_mc > floor) & (missing <= max_missing) & ~switch
    if keep is not None:
        use &= keep
    at_switches = int(switch.sum())
    switch_sd = float(np.nanmax(sd_mc[switch], initial=0.0))
    if not use.any():
        return Agreement(component, 0, int(np.sum(missing > max_missing)), 0.0, 0.0,
                         float("nan"), float("nan"), at_switches, switch_sd)
    std_ratio = np.abs(sd_p[use] / sd_mc[use] - 1.0)
    mean_gap = np.abs(pred.mean[use, i] - mean_mc[use]) / sd_mc[use]
    t = pred.t[use]
    return Agreement(
        component,
        int(use.sum()),
        int(np.sum(missing > max_missing)),
        float(std_ratio.max()),
        float(mean_gap.max()),
        float(t[np.argmax(std_ratio)]),
        float(t[np.argmax(mean_gap)]),
        at_switches,
        switch_sd,
    )


def at_switch(pred: ErrorPrediction) -> np.ndarray:
    """(n_samples, 6) bool: where a termination criterion holds a component at zero.

    The end of a maneuver, and of the plan, is the instant its criterion fires, the same in
    the prediction and the Monte Carlo: the prediction's sample there (the next
    maneuver's tau = 0, the plan's last sample) is ``error_flow.switch``'s, the criterion's
    component exactly zero, mean and variance; the Monte Carlo samples every run at the
    plant step where its executor found the criterion met (``run_plan``), so within one
    step of it (at most u dt of along-track at dt = 0.02 s, 3 mm at 0.15 m/s; more for a
    run already past the end when the criterion arms, which the prediction's switch puts
    at the arming time yet zeroes). A ratio of sds there compares the prediction's zero
    with that remainder.
    """
    first = np.r_[True, pred.maneuver[1:] != pred.maneuver[:-1]]
    switch_sample = (first & (np.arange(len(pred.t)) > 0)) | (
        np.arange(len(pred.t)) == len(pred.t) - 1)
    held = (np.abs(pred.mean) == 0.0) & (np.diagonal(pred.cov, axis1=1, axis2=2) == 0.0)
    return held & switch_sample[:, None]


def path_deviation(mc: MonteCarloResult, plan: Plan, points: int = 2000) -> np.ndarray:
    """Each kept run's largest distance (m) from the plan's nominal path, the reference
    positions at ``points`` times, over its trajectory (``MonteCarloResult.trajectories``:
    keep every run to have them all)."""
    _, ref_pose, _ = plan.reference(np.linspace(0.0, plan.duration, points))
    line = shapely.LineString(ref_pose[:, :2])
    out = np.empty(len(mc.trajectories))
    for i, track in enumerate(mc.trajectories):
        xy = track[np.isfinite(track[:, 0]), :2]
        out[i] = shapely.distance(line, shapely.points(xy)).max()
    return out
