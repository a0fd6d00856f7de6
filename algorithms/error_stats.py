"""Predicted mean and covariance of the path-following error through a plan (thesis 3.6).

Within a maneuver the reference-local error e0 = [nu_e, x_e0, y_e0, psi_e0] obeys (3.73)

    e0_dot = A0 e0 + d + J1(t)^T F + w,     A0 = [[a - b K_nu, -b K_eta0], [I, S_nu^T]]

with the underactuation residual d of (3.72) and the mean global force F rotating into the
reference frame as J1(t)^T F = e^{S1^T t} J1(0)^T F. The mean (3.74) is propagated exactly by
one matrix exponential of the system augmented with d and J1^T F (no inverse of A0, which
is singular when position is not fed back); the covariance (3.62) by the block matrix
exponential of (3.63)-(3.65), with the steady state (3.67) used when a step is long enough
for that exponential to lose precision. Across maneuvers the mean jumps by the change of
reference velocity (3.75), the covariance is continuous, and the termination criteria zero
the along-track (a, b, c, w) or heading (d, f) error at each maneuver's end (Algorithm 5),
here through the linear map of ``termination_map``, which also carries the heading and
cross-track error that an early or late switch on a turn creates.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.linalg import expm, solve_continuous_lyapunov

from algorithms.control import (
    Controller,
    closed_loop_matrix,
    plan_controllers,
    underactuation_residual,
)
from algorithms.error_flow import flow_cov, flow_mean, jacobian, remainder, switch
from algorithms.error_flow import reference_pose as flow_reference_pose
from algorithms.maneuvers import ALONG_TRACK_END, HEADING_END, Maneuver, Plan
from algorithms.model import VesselModel
from algorithms.saturated_command import SaturatedCommand, saturated_command

ALONG, CROSS, HEADING = 3, 4, 5
"""Indices of the reference-local position errors in e0."""


def covariance_propagator(A0: np.ndarray, W: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Phi = e^{A0 h} and Qd with Sigma(h) = Phi Sigma(0) Phi^T + Qd for (3.62).

    From (3.63)-(3.65): e^{M h} with M = [[-A0^T, 0], [W, A0]] gives Y1 = e^{-A0^T h} and,
    from Sigma(0) = 0, Y2, so Qd = Y2 Y1^-1 and Phi = Y1^-T. When Y1 is too ill-conditioned
    (a long step on a stable loop), the steady state Sigma_inf of (3.67) gives the exact
    Qd = Sigma_inf - Phi Sigma_inf Phi^T instead. Raises LinAlgError where the exponential
    overflows (a step far outside the model's domain, which the planner then discards).
    """
    n = A0.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A0.T
    M[n:, :n] = W
    M[n:, n:] = A0
    E = expm(M * h)
    if not np.all(np.isfinite(E)):
        raise np.linalg.LinAlgError(f"the covariance exponential over {h:.3g} s overflowed")
    Y1, Y2 = E[:n, :n], E[n:, :n]
    if np.linalg.cond(Y1) < 1e10:
        Y1_inv = np.linalg.inv(Y1)
        Qd = Y2 @ Y1_inv
        return Y1_inv.T, 0.5 * (Qd + Qd.T)
    Phi = expm(A0 * h)
    if np.max(np.linalg.eigvals(A0).real) < 0.0:
        S_inf = solve_continuous_lyapunov(A0, -W)
        Qd = S_inf - Phi @ S_inf @ Phi.T
        return Phi, 0.5 * (Qd + Qd.T)
    Phi_half, Qd_half = covariance_propagator(A0, W, h / 2.0)
    return Phi, Phi_half @ Qd_half @ Phi_half.T + Qd_half


def covariance_at(A0: np.ndarray, W: np.ndarray, Sigma0: np.ndarray, t: float) -> np.ndarray:
    """Sigma0(t) of (3.62) from Sigma0(0) after time t within one maneuver."""
    Phi, Qd = covariance_propagator(A0, W, t)
    return Phi @ Sigma0 @ Phi.T + Qd


@dataclass(frozen=True)
class ManeuverDynamics:
    """Everything the prediction needs of one maneuver, computed once per maneuver type."""

    A0: np.ndarray
    d: np.ndarray
    S1T: np.ndarray
    W: np.ndarray
    cache: dict = field(default_factory=dict, compare=False, repr=False)
    B: np.ndarray | None = None
    """[[b], [0]] (6, 2), K (2, 6) and tau_ff of the controller, and the thrust limit, for
    ``_saturated_step``; None (and an infinite limit) leave the actuator ideal."""
    K: np.ndarray | None = None
    tau_ff: np.ndarray | None = None
    thrust_max: float = np.inf

    def cached_step(self, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``step(h)``, computed once per step length (to 1e-12 s)."""
        return self._cached("step", h, self.step)

    def cached_integrator(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        """``integrator(h)``, computed once per step length (to 1e-12 s)."""
        return self._cached("int", h, self.integrator)

    def _cached(self, kind: str, h: float, make: Callable[[float], tuple]) -> tuple:
        """make(h), kept under (kind, h) and under h rounded to 1e-12 s."""
        try:
            return self.cache[kind, h]
        except KeyError:
            key = (kind, round(h, 12))
            if key not in self.cache:
                self.cache[key] = make(h)
            self.cache[kind, h] = out = self.cache[key]
            return out

    def mean_propagator(self, h: float) -> np.ndarray:
        """13x13 transition of z = [e0, 1, g] over h, with g = J1^T F rotating by S1^T (3.74)."""
        Z = np.zeros((13, 13))
        Z[:6, :6] = self.A0
        Z[:6, 6] = self.d
        Z[:6, 7:] = np.eye(6)
        Z[7:, 7:] = self.S1T
        return expm(Z * h)

    def step(self, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(mean transition, Phi, Qd) over a step of length h."""
        Phi, Qd = covariance_propagator(self.A0, self.W, h)
        return self.mean_propagator(h), Phi, Qd

    def integrator(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        """(e^{A0 h}, int_0^h e^{A0 s} ds): the exponential integrator of a constant input."""
        Z = np.zeros((12, 12))
        Z[:6, :6] = self.A0
        Z[:6, 6:] = np.eye(6)
        E = expm(Z * h)
        return E[:6, :6], E[:6, 6:]


def maneuver_dynamics(model: VesselModel, ctrl: Controller, W_nu: np.ndarray) -> ManeuverDynamics:
    """A0 (3.52), d (3.72), S1 and the noise of (3.61) for one maneuver's controller."""
    A0 = closed_loop_matrix(model, ctrl)
    b = model.b
    d = np.zeros(6)
    d[:3] = underactuation_residual(model, ctrl.nu_r)
    S1T = np.zeros((6, 6))
    r = ctrl.nu_r[2]
    S1T[:2, :2] = np.array([[0.0, r], [-r, 0.0]])
    W = np.zeros((6, 6))
    W[:3, :3] = W_nu
    B = np.vstack([b, np.zeros((3, 2))])
    return ManeuverDynamics(A0, d, S1T, W, B=B, K=ctrl.K, tau_ff=ctrl.tau_ff,
                            thrust_max=float(model.limits.thrust_max))


@dataclass(frozen=True)
class ErrorPrediction:
    """Predicted error statistics at sample times of a plan (reference-local and global)."""

    t: np.ndarray
    maneuver: np.ndarray
    tau: np.ndarray
    ref_pose: np.ndarray
    ref_nu: np.ndarray
    mean: np.ndarray
    cov: np.ndarray

    @cached_property
    def mean_pose(self) -> np.ndarray:
        """Predicted mean pose: eta_r + J(psi_r) eta_e0 (3.58)."""
        c, s = np.cos(self.ref_pose[:, 2]), np.sin(self.ref_pose[:, 2])
        ex, ey = self.mean[:, ALONG], self.mean[:, CROSS]
        return self.ref_pose + np.stack(
            [c * ex - s * ey, s * ex + c * ey, self.mean[:, HEADING]], axis=-1
        )

    def std(self, index: int) -> np.ndarray:
        """Standard deviation of one reference-local error component."""
        return np.sqrt(np.maximum(self.cov[:, index, index], 0.0))

    @cached_property
    def global_cov(self) -> np.ndarray:
        """Sigma(t) = J2 Sigma0 J2^T (3.66)."""
        J2 = np.zeros((len(self.t), 6, 6))
        J2[:, :3, :3] = np.eye(3)
        c, s = np.cos(self.ref_pose[:, 2]), np.sin(self.ref_pose[:, 2])
        J2[:, 3, 3], J2[:, 3, 4], J2[:, 4, 3], J2[:, 4, 4] = c, -s, s, c
        J2[:, 5, 5] = 1.0
        return J2 @ self.cov @ np.transpose(J2, (0, 2, 1))


def termination_map(letter: str, nu_r: np.ndarray) -> np.ndarray | None:
    """Linear map of e0 at a maneuver's end by its termination criterion (3.6.6).

    The thesis zeroes the along-track (a, b, c, w) or heading (d, f) error. A run that is
    behind by x_e0 ends dt = -x_e0 / u_r later, while its pose moves at nu_r relative to the
    fixed end pose, so its cross-track and heading errors at the switch are
    y - (v_r / u_r) x and psi - (r_r / u_r) x; likewise dt = -psi_e0 / r_r for the heading
    criterion. On straight legs this is exactly the thesis's zeroing; on turns it keeps the
    heading and cross-track error that the early or late switch creates.
    """
    index = termination_index(letter, nu_r)
    if index is None:
        return None
    T = np.eye(6)
    T[3:, index] -= nu_r / (nu_r[0] if index == ALONG else nu_r[2])
    return T


def termination_index(letter: str, nu_r: np.ndarray) -> int | None:
    """The error a maneuver's termination criterion zeroes (3.6.6): ALONG for a, b, c and
    w, HEADING for d and f, None for a maneuver that ends on time (or has no such rate)."""
    if letter in ALONG_TRACK_END and abs(nu_r[0]) > 1e-9:
        return ALONG
    if letter in HEADING_END and abs(nu_r[2]) > 1e-9:
        return HEADING
    return None


RELINEARIZE_HEADING = 0.01
RELINEARIZE_SPEED = 0.002
"""Mean heading (rad) and surge/sway (m/s) errors above which ``linearize="mean"`` (and
``"mean-path"``) relinearise."""
LINEARIZATIONS = ("mean", "mean-path", "reference")
"""Where ``predict_leg`` linearises: see its docstring."""


def _force_in_reference(f_global: np.ndarray, psi_r: float) -> np.ndarray:
    """J(psi_r)^T F: the global mean force in the reference frame (3.49), first two rows."""
    c, s = np.cos(psi_r), np.sin(psi_r)
    return np.array([c * f_global[0] + s * f_global[1], -s * f_global[0] + c * f_global[1]])


def reference_pose(m: Maneuver, tau: float) -> tuple[float, float, float]:
    """``m.reference(tau)`` for one scalar tau, in plain floats (no array overhead)."""
    return flow_reference_pose(m.start, m.nu_r, float(tau))


def _gaussian_correction(nu_r: np.ndarray, mean: np.ndarray, cov: np.ndarray, f_ref: np.ndarray
                         ) -> np.ndarray:
    """E[g(e)] - g(E[e]) for the terms g of the exact error dynamics that are nonlinear in
    the error (the rotations by psi_e of the velocity and of the force; see
    ``error_flow.jacobian``), with e ~ N(mean, cov).

    For jointly normal (x, psi), E[x e^{i psi}] = (E[x] + i Cov(x, psi)) E[e^{i psi}] and
    E[e^{i psi}] = e^{i mu - sigma^2 / 2} (Stein's lemma), so the expectation is exact. The
    heading spread shortens the mean velocity along the reference (cos psi_e < 1 on average)
    and a surge error correlated with heading error drifts the mean across it: terms of the
    second order that (3.74), propagating the mean alone, drops; the Monte Carlo of the
    nonlinear plant shows them in the cross-track mean of every turn.
    """
    mu, var = float(mean[HEADING]), float(cov[HEADING, HEADING])
    k = math.exp(-0.5 * var)
    c, s = math.cos(mu), math.sin(mu)
    u, v = float(nu_r[0] + mean[0]), float(nu_r[1] + mean[1])
    cu, cv = float(cov[0, HEADING]), float(cov[1, HEADING])
    fx, fy = float(f_ref[0]), float(f_ref[1])
    out = np.zeros(6)
    out[0] = (k - 1.0) * (c * fx + s * fy)
    out[1] = (k - 1.0) * (-s * fx + c * fy)
    out[ALONG] = (k - 1.0) * (c * u - s * v) - k * (s * cu + c * cv)
    out[CROSS] = (k - 1.0) * (s * u + c * v) + k * (c * cu - s * cv)
    return out


def _batch_covariance_steps(
    A: np.ndarray, W: np.ndarray, h: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(Phi, Qd) of (3.62) for a stack of short steps, by one batched Van Loan exponential."""
    n = A.shape[-1]
    N = np.zeros((len(A), 2 * n, 2 * n))
    N[:, :n, :n] = -A
    N[:, :n, n:] = W
    N[:, n:, n:] = np.transpose(A, (0, 2, 1))
    E = expm(N * h[:, None, None])
    Phi = np.transpose(E[:, n:, n:], (0, 2, 1))
    Qd = Phi @ E[:, :n, n:]
    return Phi, 0.5 * (Qd + np.transpose(Qd, (0, 2, 1)))


def _midpoint_step(
    dyn: ManeuverDynamics,
    m: Maneuver,
    mean: np.ndarray,
    tau: float,
    h: float,
    f_global: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean after h by the exponential midpoint rule on the exact error dynamics, with the
    midpoint error and force at which ``error_flow.jacobian`` gives the covariance step.

    e(h) = e^{A0 h} e + int e^{A0 s} ds (d + J1^T F + N(e_mid)), with the remainder N of
    the exact dynamics (``error_flow.remainder``) taken at a predicted midpoint: second
    order in h, and it reuses the maneuver's cached propagators instead of an exponential per step.
    """
    f_mid = _force_in_reference(f_global, m.start[2] + m.nu_r[2] * (tau + 0.5 * h))
    forcing = dyn.d.copy()
    forcing[:2] += f_mid
    Phi_half, Gam_half = dyn.cached_integrator(0.5 * h)
    Phi, Gam = dyn.cached_integrator(h)
    e_mid = Phi_half @ mean + Gam_half @ (forcing + remainder(m.nu_r, mean, *f_mid))
    new_mean = Phi @ mean + Gam @ (forcing + remainder(m.nu_r, e_mid, *f_mid))
    return new_mean, e_mid, f_mid


@dataclass(frozen=True)
class LegPrediction:
    """Algorithm 5 over one maneuver: samples from tau = 0 and the state after its end.

    ``mean``/``cov`` at ``tau`` are before any gate at that sample; ``end_mean``/``end_cov``
    are after the termination criterion, in the end pose's frame, before the next
    maneuver's velocity jump (3.75).
    """

    tau: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    end_mean: np.ndarray
    end_cov: np.ndarray


def predict_leg(
    m: Maneuver,
    dyn: ManeuverDynamics,
    prev_nu: np.ndarray,
    mean: np.ndarray,
    cov: np.ndarray,
    taus: np.ndarray,
    *,
    f_global: np.ndarray,
    linearize: str = "mean",
    max_step: float = np.inf,
) -> LegPrediction:
    """One maneuver of Algorithm 5, from the previous maneuver's end state.

    The mean first jumps by the change of reference velocity from ``prev_nu`` (3.75; the
    plan's start velocity for the first maneuver, with a zero mean). Between the sample
    points ``taus`` (starting at 0) the error is propagated in steps of at most
    ``max_step``. Every step is exact for the dynamics linearised at the reference
    (``"reference"``, and wherever the mean is small), or, where the mean is large, by the
    exponential midpoint rule with the covariance through the Jacobian at the midpoint
    (``"mean"``) or through the reference linearisation's cached propagator
    (``"mean-path"``: no exponential per step; ``collision.leg_with_gates`` runs it
    compiled, with the gates of Algorithm 7). The termination criterion closes the leg, at
    the shifted switch time unless ``"reference"``.
    """
    if linearize not in LINEARIZATIONS:
        raise ValueError(f"linearize must be one of {LINEARIZATIONS}, got {linearize!r}")
    mean = mean.copy()
    mean[:3] -= m.nu_r - prev_nu
    edges = np.append(taus, m.duration)
    out_mean, out_cov = [], []
    for j, tau0 in enumerate(np.asarray(taus, dtype=float).tolist()):
        # no step changes an array in place: the samples need no copies
        out_mean.append(mean)
        out_cov.append(cov)
        span = edges[j + 1] - tau0
        pieces = max(1, math.ceil(span / max_step - 1e-9))
        h = span / pieces
        for i in range(pieces):
            mean, cov = _step(dyn, m, mean, cov, tau0 + i * h, h, f_global, linearize)
    mean, cov = leg_end(dyn, m, mean, cov, f_global, linearize)
    return LegPrediction(np.asarray(taus, dtype=float), np.array(out_mean), np.array(out_cov),
                         mean, cov)


def leg_end(
    dyn: ManeuverDynamics,
    m: Maneuver,
    mean: np.ndarray,
    cov: np.ndarray,
    f_global: np.ndarray,
    linearize: str,
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance after maneuver m's termination criterion (3.6.6): at the
    shifted switch time (``error_flow.switch``), or by the linear map alone for
    ``"reference"``."""
    index = termination_index(m.letter, m.nu_r)
    if index is None:
        return mean, cov
    if linearize != "reference":
        return switch(mean, np.ascontiguousarray(cov), m.nu_r, m.start, m.duration,
                      index == ALONG, dyn.A0, dyn.d, dyn.W, f_global)
    T_end = termination_map(m.letter, m.nu_r)
    return T_end @ mean, T_end @ cov @ T_end.T


def _step(
    dyn: ManeuverDynamics,
    m: Maneuver,
    mean: np.ndarray,
    cov: np.ndarray,
    tau: float,
    h: float,
    f_global: np.ndarray,
    linearize: str,
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance after one step of length h from tau within maneuver m."""
    sat = _saturation(dyn, mean, cov) if linearize == "mean" else None
    if sat is not None:
        pieces = max(1, math.ceil(h / SATURATED_STEP - 1e-9))
        for i in range(pieces):
            # the midpoint rule: the thruster linearised half way, predicted from the start
            t, dt = tau + i * h / pieces, h / pieces
            half = _saturated_step(dyn, m, mean, cov, t, 0.5 * dt, f_global,
                                   sat if i == 0 else None)
            mid = saturated_command(dyn.tau_ff - dyn.K @ half[0], dyn.K @ half[1] @ dyn.K.T,
                                    dyn.thrust_max)
            mean, cov = _saturated_step(dyn, m, mean, cov, t, dt, f_global, mid)
        return mean, cov
    large = abs(mean[HEADING]) > RELINEARIZE_HEADING or max(abs(mean[0]), abs(mean[1])) > (
        RELINEARIZE_SPEED
    )
    start_mean, start_cov = mean, cov
    if linearize == "reference" or not large:
        M, Phi, Qd = dyn.cached_step(h)
        g = np.zeros(6)
        g[:2] = _force_in_reference(f_global, m.start[2] + m.nu_r[2] * tau)
        mean = (M @ np.concatenate([mean, [1.0], g]))[:6]
    elif linearize == "mean":
        mean, e_mid, f_mid = _midpoint_step(dyn, m, mean, tau, h, f_global)
        A = jacobian(dyn.A0, m.nu_r, e_mid, *f_mid)
        Phi, Qd = (x[0] for x in _batch_covariance_steps(A[None], dyn.W, np.array([h])))
    else:
        mean = _midpoint_step(dyn, m, mean, tau, h, f_global)[0]
        Phi, Qd = dyn.cached_step(h)[1:]
    cov = Phi @ cov @ Phi.T + Qd
    if linearize == "mean":
        # the second-order terms as a forcing held over the step, at its average error
        f_mid = _force_in_reference(f_global, m.start[2] + m.nu_r[2] * (tau + 0.5 * h))
        forcing = _gaussian_correction(m.nu_r, 0.5 * (start_mean + mean),
                                       0.5 * (start_cov + cov), f_mid)
        mean = mean + dyn.cached_integrator(h)[1] @ forcing
    return mean, cov


SATURATED_STEP = 0.5
"""Longest step (s of maneuver time) while the command saturates, by the midpoint rule
(``_step``): after a start from rest as close to the Monte Carlo as steps of 0.1 s that
hold the start's linearisation, at 40% of their cost."""
SATURATION_REACH_SD = 4.0
"""The command is taken as within the thrust limit while its mean is this many sd inside."""
NEGLIGIBLE_GAIN = 0.005
"""Saturation with an effective gain this close to I (and pace to 1) is left out."""


def _saturation(dyn: ManeuverDynamics, mean: np.ndarray, cov: np.ndarray
                ) -> SaturatedCommand | None:
    """The statistically linearised thruster at (mean, cov), or None while the command
    stays within the thrust limit (its mean's magnitude plus SATURATION_REACH_SD sd, an
    upper bound from the trace) or saturates too rarely to matter (NEGLIGIBLE_GAIN)."""
    if not np.isfinite(dyn.thrust_max):
        return None
    tau = dyn.tau_ff - dyn.K @ mean
    C = dyn.K @ cov @ dyn.K.T
    if math.hypot(*tau) + SATURATION_REACH_SD * math.sqrt(max(C[0, 0] + C[1, 1], 0.0)) <= (
            dyn.thrust_max):
        return None
    sat = saturated_command(tau, C, dyn.thrust_max)
    if 1.0 - sat.pace < 1e-3 and np.max(np.abs(np.eye(2) - sat.gain)) < NEGLIGIBLE_GAIN:
        return None
    return sat


def _saturated_step(
    dyn: ManeuverDynamics,
    m: Maneuver,
    mean: np.ndarray,
    cov: np.ndarray,
    tau: float,
    h: float,
    f_global: np.ndarray,
    sat: SaturatedCommand | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One step of h (maneuver time) on the real actuator for ``"mean"``, by statistical
    linearisation of the thrust limit (``saturation.saturated_command``; not in the
    thesis), with the second-order terms of ``_gaussian_correction``.

    The applied force is E[sat(tau)] + N (tau - E[tau]) for the Gaussian command tau, so
    the mean error moves by the mean applied force, B (E[sat] - E[tau]) added to (3.73),
    and the spread through A0 + B (I - N) K. The executor's clock runs at the mean pace
    E[min(1, L/|tau|)]: the step lasts h / pace, the reference moves at pace nu_r (the
    position errors grow by (1 - pace) nu_r and the frame turns at pace r_r), and the
    pace's own spread (a run whose command is larger waits longer) enters the spread's
    dynamics. The linearisation ``sat`` (default: at the step's start) is held over the
    step; the mean follows it with the exact remainder by ``error_flow.flow_mean``, the
    covariance by ``flow_cov`` at the mean's Jacobian. The mean force turns with the
    step's real time (the reference's heading moves only pace of that: a second-order
    error for a current).
    """
    tau_bar = dyn.tau_ff - dyn.K @ mean
    if sat is None:
        sat = saturated_command(tau_bar, dyn.K @ cov @ dyn.K.T, dyn.thrust_max)
    pace = max(sat.pace, 1e-3)
    lost = dyn.B @ (np.eye(2) - sat.gain) @ dyn.K
    A = dyn.A0 + lost
    A[ALONG, CROSS] *= pace
    A[CROSS, ALONG] *= pace
    f_ref = _force_in_reference(f_global, m.start[2] + m.nu_r[2] * tau)
    forcing = dyn.d + dyn.B @ (sat.mean - tau_bar) - lost @ mean
    forcing[3:] += (1.0 - pace) * m.nu_r
    forcing += _gaussian_correction(m.nu_r, mean, cov, f_ref)
    A_cov = jacobian(A, m.nu_r, mean, *f_ref)
    # the pace's own spread, dp/de = -p' K: a run whose command is larger waits longer
    # for its reference, and lives more real time per unit of maneuver time
    pace_row = -sat.pace_gain @ dyn.K
    rate = A @ mean + forcing + remainder(m.nu_r, mean, *f_ref)
    rate[:2] += f_ref
    A_cov = A_cov - np.outer(rate, pace_row) / pace
    A_cov[3:] -= np.outer(m.nu_r, pace_row)
    h_real = h / pace
    mean = flow_mean(np.ascontiguousarray(mean), tau, h_real, m.nu_r, float(m.start[2]), A,
                     forcing, f_global, True)
    return mean, flow_cov(np.ascontiguousarray(cov), A_cov, dyn.W, h_real, True)


def predict(
    plan: Plan,
    model: VesselModel,
    *,
    dt: float = 0.5,
    controllers: tuple[Controller, ...] | None = None,
    W_nu: np.ndarray | None = None,
    linearize: str = "mean",
) -> ErrorPrediction:
    """Algorithm 5 over a whole plan, sampled every ``dt`` within each maneuver.

    Samples sit at tau = 0, dt, 2 dt, ... < T_k of every maneuver k (tau = 0 after the
    transition of (3.75)) and one last sample at the plan's end after its termination
    criterion. The mean force is the model's (fU, fV); ``W_nu`` defaults to the model's.

    ``linearize="reference"`` is the thesis's method: one linearisation per maneuver at
    e0 = 0, closed form (3.74)/(3.65) per step. ``"mean"`` (default) relinearises at the
    predicted mean wherever it is large (``_step``), which the Monte Carlo of the
    nonlinear plant shows is needed after a start from rest and at large velocity steps,
    and on a vessel with a thrust limit carries its saturation and the executor's pacing
    wherever the command reaches it (``_saturated_step``; not ``"mean-path"``, the twin
    of the planner's compiled legs, which assume the force applied, nor ``"reference"``).
    """
    controllers = plan_controllers(model, plan) if controllers is None else controllers
    W_nu = model.W_nu if W_nu is None else W_nu
    f_global = np.array([model.param("fU"), model.param("fV")])
    dyn_cache: dict[int, ManeuverDynamics] = {}
    mean, cov, prev_nu = np.zeros(6), np.zeros((6, 6)), plan.start_nu
    legs = []
    for m, ctrl in zip(plan.maneuvers, controllers, strict=True):
        if id(ctrl) not in dyn_cache:
            dyn_cache[id(ctrl)] = maneuver_dynamics(model, ctrl, W_nu)
        taus = np.arange(0.0, m.duration - 1e-9, dt)
        leg = predict_leg(m, dyn_cache[id(ctrl)], prev_nu, mean, cov, taus, f_global=f_global,
                          linearize=linearize)
        legs.append(leg)
        mean, cov, prev_nu = leg.end_mean, leg.end_cov, m.nu_r
    return assemble_prediction(plan, legs)


def assemble_prediction(plan: Plan, legs: list[LegPrediction]) -> ErrorPrediction:
    """One ErrorPrediction from the legs of a plan, with a last sample at the plan's end."""
    k = np.concatenate([np.full(len(leg.tau), i) for i, leg in enumerate(legs)]
                       + [[len(legs) - 1]]).astype(int)
    tau = np.concatenate([leg.tau for leg in legs] + [[plan.maneuvers[-1].duration]])
    starts = plan.starts
    ref_pose = np.empty((len(k), 3))
    ref_nu = np.empty((len(k), 3))
    for i, m in enumerate(plan.maneuvers):
        sel = k == i
        ref_pose[sel] = m.reference(tau[sel])
        ref_nu[sel] = m.nu_r
    return ErrorPrediction(
        t=starts[k] + tau,
        maneuver=k,
        tau=tau,
        ref_pose=ref_pose,
        ref_nu=ref_nu,
        mean=np.concatenate([leg.mean for leg in legs] + [legs[-1].end_mean[None]]),
        cov=np.concatenate([leg.cov for leg in legs] + [legs[-1].end_cov[None]]),
    )
