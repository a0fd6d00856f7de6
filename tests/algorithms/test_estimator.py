"""The estimator against the true nonlinear plant: errors agree with the predicted covariance,
outliers are gated, a dropout grows the covariance."""

from __future__ import annotations

import numpy as np

from algorithms.error_stats import plan_controllers
from algorithms.estimator import (
    Estimate,
    EstimatorNoise,
    initial,
    predict,
    update_heading,
    update_position,
)
from algorithms.execution import PlanExecutor
from algorithms.maneuvers import PlanItem, build_plan, trim_library
from algorithms.model import load_vessel
from sim.plant import Plant, PlantState

HEADING_SD = np.deg2rad(1.0)
POSITION_SD = 0.02
DT = 0.02
NOISE = EstimatorNoise()


def _fly(seed: int, duration: float = 60.0, outlier_every: int = 0, dropout=(0.0, 0.0)):
    """Fly ``ecbaf`` on the plant, filtering compass (8 Hz) and fixes (1.75 Hz).

    Returns per-measurement rows (t, error (3,), std (3,)) and the counts of rejections.
    """
    vessel = load_vessel("icebreaker")
    rng = np.random.default_rng(seed)
    plant = Plant(vessel, rng, dt=DT)
    trims = trim_library(vessel, 0.15, np.deg2rad(9.0))
    plan = build_plan([PlanItem(x) for x in "cbaf"], np.zeros(3), trims, trim_duration=8.0)
    ex = PlanExecutor(plan, plan_controllers(vessel, plan), 1)
    state = PlantState.at(1, np.zeros(3))
    est: Estimate | None = None
    rows, rejected, fixes = [], {"heading": 0, "position": 0}, 0
    next_compass, next_fix, force = 0.0, 0.0, np.zeros(2)
    t = 0.0
    stds = []
    while t < duration:
        if round(t / 0.1, 6) % 1 == 0:
            tau = ex.command(state.nu, state.eta) if not ex.done.all() else np.zeros((1, 2))
        force, _ = plant.thruster(state, tau)
        if est is not None:
            est = predict(est, vessel, force[0], t, NOISE)
        plant.step(state, force)
        ex.advance(DT, state.eta)
        t += DT
        truth = state.eta[0]
        if t >= next_compass:
            next_compass += 1 / 8
            z = truth[2] + rng.normal() * HEADING_SD
            if est is not None:
                est = predict(est, vessel, force[0], t, NOISE)
                c = update_heading(est, z, HEADING_SD**2)
                rejected["heading"] += not c.accepted
                est = c.estimate
        if t >= next_fix:
            next_fix += 1 / 1.75
            fixes += 1
            z = truth[:2] + rng.normal(size=2) * POSITION_SD
            if outlier_every and fixes % outlier_every == 0:
                z = z + np.array([5.0, -3.0])
            cov = np.eye(2) * POSITION_SD**2
            if est is None:
                est = initial(t, z, cov, truth[2] + rng.normal() * HEADING_SD, HEADING_SD**2)
            elif not dropout[0] <= t < dropout[1]:
                est = predict(est, vessel, force[0], t, NOISE)
                c = update_position(est, z, cov)
                rejected["position"] += not c.accepted
                est = c.estimate
        if est is not None:
            stds.append((t, est.position_std()))
            err = np.array([*(est.x[:2] - truth[:2]),
                            np.angle(np.exp(1j * (est.x[2] - truth[2])))])
            rows.append((t, err, np.sqrt(np.diag(est.P)[:3]), est.P[:2, :2].copy()))
    return rows, rejected, np.array(stds)


def test_errors_agree_with_predicted_covariance():
    """Normalised squared errors over 8 flights average their degrees of freedom."""
    nees_heading, nees_position = [], []
    for seed in range(8):
        rows, rejected, _ = _fly(seed)
        for t, err, std, Pxy in rows[::25]:
            if t < 5.0:
                continue
            nees_heading.append((err[2] / std[2]) ** 2)
            nees_position.append(err[:2] @ np.linalg.solve(Pxy, err[:2]))
        assert rejected["position"] <= 2
    assert 0.6 < np.mean(nees_heading) < 1.6
    assert 0.6 * 2 < np.mean(nees_position) < 1.6 * 2


def test_outliers_are_rejected():
    rows, rejected, _ = _fly(3, outlier_every=5)
    assert rejected["position"] >= 15
    errors = np.array([np.hypot(*err[:2]) for t, err, _, _ in rows if t > 5.0])
    assert errors.max() < 0.15


def test_covariance_grows_through_a_dropout_and_recovers():
    _, _, stds = _fly(4, duration=50.0, dropout=(20.0, 35.0))
    before = stds[(stds[:, 0] > 15) & (stds[:, 0] < 20), 1].max()
    during = stds[(stds[:, 0] > 20) & (stds[:, 0] < 35), 1]
    after = stds[(stds[:, 0] > 40), 1].max()
    assert during[-1] > 3 * before
    assert np.all(np.diff(during[::10]) > 0)
    assert after < 1.5 * before
