"""State estimator: an extended Kalman filter on the vessel model (thesis 3.2 with A.3 sensors).

State x = [X, Y, psi, u, v, r]: the pose in the world frame and the body velocity. The
prediction integrates the linear model of (4.2) with the applied thrust as input,

    eta_dot = J(psi) nu,    nu_dot = a nu + b tau + f(psi) + w_nu,

and two measurements correct it, each at its own time stamp: the compass heading (8 Hz)
and the ultrasonic position fix (about 1.75 Hz, with the fix's own covariance). An
innovation whose squared Mahalanobis distance exceeds the gate is rejected; between
measurements (a dropout) only the prediction runs, so the covariance grows.

Pure functions over a frozen :class:`Estimate`; the daemon's estimator task holds the
current one. Angles in radians, times in seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from algorithms.control import wrap_angle
from algorithms.model import VesselModel, f_body

MAX_STEP_S = 0.05
"""Longest integration step of the prediction; longer intervals are split."""

GATE_HEADING = 10.83
GATE_POSITION = 13.82
"""Chi-square gates at 0.1 % false rejection for one and two degrees of freedom."""


@dataclass(frozen=True)
class EstimatorNoise:
    """Process noise intensities beyond the model's W_nu, for what the model leaves out.

    ``pose`` (3,) is a random walk on X, Y (m^2/s) and psi (rad^2/s); ``velocity`` (3,) is
    added to W_nu (the unmodelled quadratic drag of the true plant).
    """

    pose: tuple[float, float, float] = (1e-5, 1e-5, 1e-5)
    velocity: tuple[float, float, float] = (1e-5, 1e-5, 1e-4)


@dataclass(frozen=True)
class Estimate:
    """The filter's state at time ``t``: mean x (6,) and covariance P (6, 6)."""

    t: float
    x: np.ndarray
    P: np.ndarray

    @property
    def pose(self) -> np.ndarray:
        """[X, Y, psi]."""
        return self.x[:3]

    @property
    def nu(self) -> np.ndarray:
        """[u, v, r]."""
        return self.x[3:]

    def position_std(self) -> float:
        """Standard deviation along the worst direction of the position error (m)."""
        return float(np.sqrt(max(np.linalg.eigvalsh(self.P[:2, :2])[-1], 0.0)))

    def heading_std(self) -> float:
        """Standard deviation of the heading (rad)."""
        return float(np.sqrt(max(self.P[2, 2], 0.0)))


def initial(
    t: float, xy: np.ndarray, xy_cov: np.ndarray, psi: float, psi_var: float,
    nu_sd: float = 0.05,
) -> Estimate:
    """The estimate from a first fix and a first heading, at rest within ``nu_sd``."""
    P = np.zeros((6, 6))
    P[:2, :2] = xy_cov
    P[2, 2] = psi_var
    P[3:, 3:] = np.eye(3) * nu_sd**2
    P[5, 5] = np.deg2rad(5.0) ** 2
    x = np.array([xy[0], xy[1], float(wrap_angle(psi)), 0.0, 0.0, 0.0])
    return Estimate(t, x, P)


def _derivative(model: VesselModel, x: np.ndarray, force: np.ndarray) -> np.ndarray:
    psi, nu = x[2], x[3:]
    c, s = np.cos(psi), np.sin(psi)
    eta_dot = np.array([c * nu[0] - s * nu[1], s * nu[0] + c * nu[1], nu[2]])
    nu_dot = model.a @ nu + model.b @ force + f_body(model.beta, psi)
    return np.concatenate([eta_dot, nu_dot])


def _jacobian(model: VesselModel, x: np.ndarray) -> np.ndarray:
    psi, (u, v, _) = x[2], x[3:]
    c, s = np.cos(psi), np.sin(psi)
    fU, fV = model.param("fU"), model.param("fV")
    F = np.zeros((6, 6))
    F[0, 2], F[1, 2] = -s * u - c * v, c * u - s * v
    F[:3, 3:] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    F[3:, 3:] = model.a
    F[3, 2], F[4, 2] = -fU * s + fV * c, -fU * c - fV * s
    return F


def predict(
    est: Estimate, model: VesselModel, force: np.ndarray, t: float, noise: EstimatorNoise
) -> Estimate:
    """The estimate at time ``t`` >= est.t under a constant applied force (tau_x, tau_y)."""
    span = t - est.t
    if span <= 0.0:
        return est
    force = np.asarray(force, dtype=float)
    q = np.zeros((6, 6))
    q[:3, :3] = np.diag(noise.pose)
    q[3:, 3:] = model.W_nu + np.diag(noise.velocity)
    steps = int(np.ceil(span / MAX_STEP_S))
    h = span / steps
    x, P = est.x.copy(), est.P
    for _ in range(steps):
        k1 = _derivative(model, x, force)
        k2 = _derivative(model, x + h * k1, force)
        Fh = _jacobian(model, x) * h
        Phi = np.eye(6) + Fh + 0.5 * Fh @ Fh
        x = x + 0.5 * h * (k1 + k2)
        P = Phi @ P @ Phi.T + q * h
    x[2] = float(wrap_angle(x[2]))
    return Estimate(t, x, 0.5 * (P + P.T))


@dataclass(frozen=True)
class Correction:
    """The result of one measurement: the new estimate, whether it was accepted, and the
    squared Mahalanobis distance of the innovation."""

    estimate: Estimate
    accepted: bool
    distance2: float


def _update(est: Estimate, H: np.ndarray, innovation: np.ndarray, R: np.ndarray,
            gate: float) -> Correction:
    S = H @ est.P @ H.T + R
    d2 = float(innovation @ np.linalg.solve(S, innovation))
    if not np.isfinite(d2) or d2 > gate:
        return Correction(est, False, d2)
    K = est.P @ H.T @ np.linalg.inv(S)
    x = est.x + K @ innovation
    x[2] = float(wrap_angle(x[2]))
    IKH = np.eye(6) - K @ H
    P = IKH @ est.P @ IKH.T + K @ R @ K.T  # Joseph form: stays symmetric positive definite
    return Correction(Estimate(est.t, x, 0.5 * (P + P.T)), True, d2)


def update_heading(est: Estimate, psi: float, var: float, gate: float = GATE_HEADING
                   ) -> Correction:
    """Correct with a compass heading psi (rad) of variance ``var``; innovation wrapped."""
    H = np.zeros((1, 6))
    H[0, 2] = 1.0
    innovation = np.array([float(wrap_angle(psi - est.x[2]))])
    return _update(est, H, innovation, np.array([[var]]), gate)


def update_position(est: Estimate, xy: np.ndarray, cov: np.ndarray,
                    gate: float = GATE_POSITION) -> Correction:
    """Correct with a position fix xy (2,) of covariance ``cov`` (2, 2)."""
    H = np.zeros((2, 6))
    H[0, 0] = H[1, 1] = 1.0
    return _update(est, H, np.asarray(xy, dtype=float) - est.x[:2], np.asarray(cov), gate)
