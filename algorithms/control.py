"""The shared control law: feedforward/feedback in reference-local coordinates (thesis 3.5).

Error convention (used everywhere in the project): e = x - r, state minus reference (the
text of 3.5.1; (3.28) prints the opposite sign). The law (3.40), with the underactuated
feedforward b_inv of (3.69), is

    tau = -K_nu nu_e - K_eta0 eta_e0 - b_inv a nu_r,   eta_e0 = J(psi_r)^T (eta - eta_r)

The gain of each maneuver is an LQR designed with scipy's CARE on the reference-local
linearisation [[a, 0], [I, S_nu(nu_r)^T]] of (3.52) (see INDEX.md: designing on the
"psi = 0" system without the kinematic coupling leaves cross-track error nearly
uncontrolled). Maneuvers without position feedback use the velocity subsystem only.
Not in the thesis (no actuator limits there): each maneuver's input weight is the
vessel's r scaled by the smallest factor that keeps its stationary command within the
thrust limit but for the vessel's ``exceedance`` fraction of the time
(``scaled_gain``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg import solve_continuous_are, solve_continuous_lyapunov
from scipy.optimize import brentq

from algorithms.model import VesselModel
from algorithms.saturation import REACH_SD, probability_outside

INPUT_SCALE_MAX = 1e4
"""Largest factor ``scaled_gain`` puts on the vessel's input weight r."""

if TYPE_CHECKING:
    from algorithms.maneuvers import Plan


class ControlError(ValueError):
    """A controller that cannot be designed or whose closed loop is unstable."""


@dataclass(frozen=True)
class Controller:
    """Gain and feedforward of one maneuver: tau = -K e0 + tau_ff."""

    K: np.ndarray
    nu_r: np.ndarray
    tau_ff: np.ndarray
    position_feedback: bool
    input_scale: float = 1.0
    """The factor on the vessel's input weight r (``scaled_gain``)."""


def b_inv(model: VesselModel) -> np.ndarray:
    """b_inv of (3.69): the u and r rows of b inverted onto the tau_x and tau_y columns."""
    b = model.b
    return np.array([[1.0 / b[0, 0], 0.0, 0.0], [0.0, 0.0, 1.0 / b[2, 1]]])


def s_nu(nu_r: np.ndarray) -> np.ndarray:
    """S_nu(nu_r) of (3.55); its transpose couples velocity into reference-local position."""
    u, v, r = nu_r
    return np.array([[0.0, -r, 0.0], [r, 0.0, 0.0], [-v, u, 0.0]])


def reference_local_system(model: VesselModel, nu_r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Open-loop reference-local error dynamics A = [[a, 0], [I, S_nu^T]], B = [[b], [0]]."""
    A = np.zeros((6, 6))
    A[:3, :3] = model.a
    A[3:, :3] = np.eye(3)
    A[3:, 3:] = s_nu(nu_r).T
    B = np.vstack([model.b, np.zeros((3, 2))])
    return A, B


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """K = R^-1 B^T P with P from the continuous algebraic Riccati equation (B.1)."""
    try:
        P = solve_continuous_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ControlError(f"LQR design failed (CARE has no stabilising solution): {exc}") from None
    return np.linalg.solve(R, B.T @ P)


def underactuation_residual(model: VesselModel, nu_r: np.ndarray) -> np.ndarray:
    """d of (3.72), (a - b b_inv a) nu_r: what the feedforward leaves of the trim's
    acceleration (sway, which the thruster cannot hold without yawing)."""
    return (model.a - model.b @ b_inv(model) @ model.a) @ np.asarray(nu_r, dtype=float)


def design_controller(
    model: VesselModel, nu_r: np.ndarray, position_feedback: bool
) -> Controller:
    """The LQR controller of one maneuver (3.41), with Q and R from the vessel's A.5-A.7,
    R scaled by ``scaled_gain``."""
    nu_r = np.asarray(nu_r, dtype=float)
    K, scale = scaled_gain(model, nu_r, position_feedback)
    return Controller(K, nu_r, -b_inv(model) @ model.a @ nu_r, position_feedback, scale)


def _lqr(model: VesselModel, nu_r: np.ndarray, position_feedback: bool, scale: float
         ) -> np.ndarray:
    """K (2, 6) of (3.41) with the input weight scale r."""
    A, B = reference_local_system(model, nu_r)
    R = np.diag(model.control.r) * scale
    K = np.zeros((2, 6))
    if position_feedback:
        K[:] = lqr_gain(A, B, np.diag(model.control.q_position), R)
    else:
        K[:, :3] = lqr_gain(A[:3, :3], B[:3], np.diag(model.control.q_velocity), R)
    return K


def stationary_exceedance(model: VesselModel, nu_r: np.ndarray, K: np.ndarray,
                          position_feedback: bool) -> float:
    """P(|tau| > thrust_max) for the stationary command of a maneuver held long under the
    model's process noise: the error's stationary mean (from d, 3.72) and covariance
    (3.67) of the regulated subsystem, through tau = tau_ff - K e0. 1 if that subsystem's
    closed loop is unstable."""
    n = 6 if position_feedback else 3
    A, B = reference_local_system(model, nu_r)
    A0 = (A - B @ K)[:n, :n]
    if not np.max(np.linalg.eigvals(A0).real) < 0.0:
        return 1.0
    W = np.zeros((n, n))
    W[:3, :3] = model.W_nu
    d = np.zeros(n)
    d[:3] = underactuation_residual(model, nu_r)
    Sigma = solve_continuous_lyapunov(A0, -W)
    mean = -np.linalg.solve(A0, d)
    tau = -b_inv(model) @ model.a @ nu_r - K[:, :n] @ mean
    cov = K[:, :n] @ Sigma @ K[:, :n].T
    if math.hypot(*tau) + REACH_SD * math.sqrt(max(cov[0, 0] + cov[1, 1], 0.0)) <= (
            model.limits.thrust_max):  # beyond REACH_SD sd: nothing to integrate
        return 0.0
    return probability_outside(tau, cov, model.limits.thrust_max)


def scaled_gain(model: VesselModel, nu_r: np.ndarray, position_feedback: bool
                ) -> tuple[np.ndarray, float]:
    """The gain K of one maneuver and the factor s >= 1 on the vessel's input weight r it
    is designed with: 1 when the stationary command (``stationary_exceedance``) is above
    the thrust limit at most the vessel's ``exceedance`` fraction of the time, else the s
    at which it is exactly that (bisected in log s, to 1%): a lighter touch on a noisier
    vessel, where the thesis's gains would ask for force the thruster does not have.
    INPUT_SCALE_MAX where even that exceeds the target; 1 for a trim whose feedforward
    alone is beyond the limit (no gain helps) and for an ideal actuator. The transients
    after a switch are not in it: the prediction carries their saturation
    (``error_stats._saturated_step``)."""
    target, limit = model.control.exceedance, model.limits.thrust_max
    K = _lqr(model, nu_r, position_feedback, 1.0)
    tau_ff = -b_inv(model) @ model.a @ np.asarray(nu_r, dtype=float)
    if target >= 1.0 or not np.isfinite(limit) or math.hypot(*tau_ff) >= limit or (
            stationary_exceedance(model, nu_r, K, position_feedback) <= target):
        return K, 1.0

    def excess(log_scale: float) -> float:
        K = _lqr(model, nu_r, position_feedback, math.exp(log_scale))
        return stationary_exceedance(model, nu_r, K, position_feedback) - target

    top = math.log(INPUT_SCALE_MAX)
    scale = INPUT_SCALE_MAX if excess(top) > 0.0 else math.exp(
        brentq(excess, 0.0, top, xtol=0.01))
    return _lqr(model, nu_r, position_feedback, scale), scale


def closed_loop_matrix(model: VesselModel, ctrl: Controller) -> np.ndarray:
    """A0 of (3.52): the reference-local closed loop [[a - b K_nu, -b K_eta0], [I, S_nu^T]]."""
    A, B = reference_local_system(model, ctrl.nu_r)
    return A - B @ ctrl.K


def closed_loop_margin(model: VesselModel, ctrl: Controller) -> float:
    """Largest real part of the closed-loop poles that the controller regulates.

    With position feedback all six; without it the velocity subsystem (position error is
    then open loop by design).
    """
    A0 = closed_loop_matrix(model, ctrl)
    block = A0 if ctrl.position_feedback else A0[:3, :3]
    return float(np.max(np.linalg.eigvals(block).real))


def check_closed_loop(
    model: VesselModel, nu_refs: dict[str, np.ndarray], plant: VesselModel | None = None
) -> None:
    """Raise ControlError if any maneuver's closed loop is unstable.

    The controllers are designed on ``model``; ``plant`` (default: the same model) is the
    dynamics they are closed around, so a learned estimate can be checked against itself
    or a design against another model.
    """
    plant = model if plant is None else plant
    for letter, nu_r in nu_refs.items():
        ctrl = design_controller(model, nu_r, letter in "abcw")
        margin = closed_loop_margin(plant, ctrl)
        if not margin < 0.0:
            raise ControlError(
                f"closed loop of maneuver '{letter}' is unstable (pole real part {margin:.3g})"
            )


def stability_check(nu_refs: dict[str, np.ndarray]) -> Callable[[VesselModel], str | None]:
    """The learner's guard for a plan's maneuvers (letter -> nu_r): the one-line reason a
    candidate model's closed loops fail ``check_closed_loop``, or None when they hold."""

    def check(model: VesselModel) -> str | None:
        try:
            check_closed_loop(model, nu_refs)
        except ControlError as exc:
            return str(exc)
        return None

    return check


def plan_controllers(model: VesselModel, plan: Plan) -> tuple[Controller, ...]:
    """One LQR controller per maneuver, designed once per distinct (letter, nu_r).

    Raises ControlError when a maneuver's closed loop around ``model`` is not stable.
    """
    cache: dict[tuple, Controller] = {}
    out = []
    for m in plan.maneuvers:
        key = (m.letter, *np.round(m.nu_r, 12))
        if key not in cache:
            ctrl = design_controller(model, m.nu_r, m.position_feedback)
            margin = closed_loop_margin(model, ctrl)
            if not margin < 0.0:
                raise ControlError(
                    f"closed loop of maneuver '{m.letter}' is unstable "
                    f"(pole real part {margin:.3g})"
                )
            cache[key] = ctrl
        out.append(cache[key])
    return tuple(out)


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Angle wrapped to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def reference_local_error(
    nu: np.ndarray, eta: np.ndarray, nu_r: np.ndarray, eta_r: np.ndarray
) -> np.ndarray:
    """e0 = [nu - nu_r, J(psi_r)^T (eta - eta_r)] of (3.37), heading error wrapped.

    Works on single states (3,) or batches (n, 3); returns (..., 6).
    """
    nu, eta, eta_r = np.asarray(nu), np.asarray(eta), np.asarray(eta_r)
    d = eta - eta_r
    c, s = np.cos(eta_r[..., 2]), np.sin(eta_r[..., 2])
    along = c * d[..., 0] + s * d[..., 1]
    cross = -s * d[..., 0] + c * d[..., 1]
    return np.concatenate(
        [nu - nu_r, np.stack([along, cross, wrap_angle(d[..., 2])], axis=-1)], axis=-1
    )


def control_law(
    ctrl: Controller, nu: np.ndarray, eta: np.ndarray, eta_r: np.ndarray
) -> np.ndarray:
    """tau of (3.40) for one state (3,) or a batch (n, 3) against the reference pose eta_r."""
    e0 = reference_local_error(nu, eta, ctrl.nu_r, eta_r)
    return ctrl.tau_ff - e0 @ ctrl.K.T
