"""The learner on every Monte Carlo run: the measured spread of its estimates, sample by sample.

Each run flies the plan on the true plant (``tools.learning_runs``) and the learner's own batch
update (``algorithms.learning.batch_update``, the regression the daemon's learner runs, here
without its refusal guards, which would censor the spread being measured) takes the run's
samples one at a time. Each run draws its a priori estimate from N(truth, P0): an estimate
that starts exactly at the truth spreads by W(E[R^-1] - E[R^-1 R0 R^-1]), not by the
W E[R^-1] that the prediction (``algorithms.convergence``) states.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from algorithms.convergence import ConvergencePrediction
from algorithms.learning import LearningData, ParameterEstimate, batch_update
from algorithms.model import VesselModel


@dataclass(frozen=True)
class MeasuredConvergence:
    """Sample standard deviation of each free parameter's estimate across runs after sample
    j of maneuver k (one row per (k, j) asked for), its 95% interval, and the runs counted
    (a run that ended the maneuver before sample j has none there; NaN where fewer than
    half the runs have the sample)."""

    std: np.ndarray
    low: np.ndarray
    high: np.ndarray
    runs: np.ndarray


def sample_points(pred: ConvergencePrediction) -> list[tuple[int, int]]:
    """(maneuver, sample within it) of each of the prediction's learning samples."""
    out, last, j = [], -1, 0
    for k in pred.maneuver.tolist():
        j = j + 1 if k == last else 0
        out.append((k, j))
        last = k
    return out


def _samples(data: LearningData, a: int, b: int) -> LearningData:
    return LearningData(data.nu[a:b], data.tau[a:b], data.cos_psi[a:b], data.sin_psi[a:b],
                        data.accel[a:b], data.dt[a:b])


def measure_convergence(
    runs: list[list[LearningData]],
    vessel: VesselModel,
    truth: np.ndarray,
    free: np.ndarray,
    P0: np.ndarray,
    points: list[tuple[int, int]],
    rng: np.random.Generator,
) -> MeasuredConvergence:
    """The learner on every run's data (maneuver by maneuver, in batches that end at the
    samples asked for), its free parameters' spread at ``points`` (maneuver k, sample j
    within it). P0 is the n_free
    a priori covariance; the estimates start at truth + N(0, P0), with information P0^-1."""
    free = np.asarray(free, dtype=bool)
    info0 = np.linalg.inv(P0)
    chol = np.linalg.cholesky(P0)
    wanted: dict[int, list[int]] = {}
    for k, j in points:
        wanted.setdefault(k, []).append(j)
    where = {p: i for i, p in enumerate(points)}
    est = np.full((len(runs), len(points), int(free.sum())), np.nan)
    for r, run in enumerate(runs):
        beta = np.array(truth, dtype=float)
        beta[free] += chol @ rng.standard_normal(int(free.sum()))
        estimate = ParameterEstimate(beta, free, info0)
        for k, data in enumerate(run):
            done = 0
            for j in [*sorted(set(wanted.get(k, []))), len(data) - 1]:
                if j >= len(data) or j < done:
                    continue
                # batches end at the samples asked for: least squares does not depend on
                # how the samples are batched (4.28), so this is sample by sample
                estimate = batch_update(estimate, _samples(data, done, j + 1), vessel.W_nu,
                                        vessel.W_s)
                done = j + 1
                i = where.get((k, j))
                if i is not None:
                    est[r, i] = estimate.beta[free]
    count = np.sum(np.isfinite(est[:, :, 0]), axis=0)
    std = np.full(est.shape[1:], np.nan)
    few = count < max(2, len(runs) // 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        std[~few] = np.nanstd(est[:, ~few], axis=0, ddof=1)
        dof = np.maximum(count - 1, 1)[:, None]
        low = std * np.sqrt(dof / chi2.ppf(0.975, dof))
        high = std * np.sqrt(dof / chi2.ppf(0.025, dof))
    return MeasuredConvergence(std, low, high, count)
