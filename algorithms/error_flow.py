"""The exact error dynamics of one maneuver, compiled (numba): thesis (3.73) and beyond.

Within a maneuver the reference-local error e0 = [nu_e, x_e0, y_e0, psi_e0] obeys
e0' = A0 e0 + d + J1^T F + N(e0), with N the force's rotation by psi_e and the kinematics
beyond first order that (3.52) drops (``remainder``). ``error_stats`` propagates it through
cached matrix exponentials on the planner's fixed steps; what has no cached step, a leg's
last partial step and the time shift of a termination criterion (``switch``), is
integrated here by the classical Runge-Kutta rule, a few microseconds a step where a
matrix exponential through scipy costs tens. The closed loops are slow (poles no faster
than about -0.4 /s, ||A0|| about 2.4 /s on trim b), so at RK4_STEP the rule stays within
about 1e-5 of the exact covariance over a shift of seconds (the tests compare with the
exponential), far below what the prediction's other approximations leave.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from algorithms.approaches import displacement
from algorithms.execution import ARM_WINDOW_S, TIMEOUT_S
from algorithms.small_linalg import matmul, matvec, sandwich

ALONG, CROSS, HEADING = 3, 4, 5
RK4_STEP = 0.1
"""Longest Runge-Kutta step (s)."""
@njit(cache=True)
def remainder(nu_r: np.ndarray, mean: np.ndarray, fx: float, fy: float) -> np.ndarray:
    """What the exact error dynamics add to A0 e + d + J1^T F at ``mean`` (force (fx, fy)
    in the reference frame): the force's rotation by psi_e and the kinematics beyond first
    order (see ``jacobian``)."""
    ue, ve, psi = mean[0], mean[1], mean[HEADING]
    ur, vr = nu_r[0], nu_r[1]
    c, s = math.cos(psi), math.sin(psi)
    u, v = ur + ue, vr + ve
    out = np.zeros(6)
    out[0] = c * fx + s * fy - fx
    out[1] = -s * fx + c * fy - fy
    out[ALONG] = c * u - s * v - ur - ue + vr * psi
    out[CROSS] = s * u + c * v - vr - ve - ur * psi
    return out


@njit(cache=True)
def jacobian(A0: np.ndarray, nu_r: np.ndarray, mean: np.ndarray, fx: float, fy: float
             ) -> np.ndarray:
    """Jacobian of the exact error dynamics at ``mean``.

    The exact reference-local kinematics are [x, y]' = R(psi_e) [u, v] - [u_r, v_r]
    + r_r [y, -x] and the force is R(psi_e)^T J(psi_r)^T F; (3.52) keeps their first order
    at e0 = 0. Far from it (a start from rest, a large velocity step at a transition) the
    products psi_e u_e matter.
    """
    psi = mean[HEADING]
    u, v, r_r = nu_r[0] + mean[0], nu_r[1] + mean[1], nu_r[2]
    c, s = math.cos(psi), math.sin(psi)
    A = A0.copy()
    A[ALONG, :] = 0.0
    A[CROSS, :] = 0.0
    A[ALONG, 0], A[ALONG, 1], A[ALONG, CROSS], A[ALONG, HEADING] = c, -s, r_r, -s * u - c * v
    A[CROSS, 0], A[CROSS, 1], A[CROSS, ALONG], A[CROSS, HEADING] = s, c, -r_r, c * u - s * v
    A[0, HEADING] += -s * fx + c * fy
    A[1, HEADING] += -c * fx - s * fy
    return A


@njit(cache=True)
def _rate(e: np.ndarray, t: float, nu_r: np.ndarray, psi0: float, A0: np.ndarray,
          d: np.ndarray, f_global: np.ndarray, nonlinear: bool) -> np.ndarray:
    """e0' at maneuver time t: A0 e + d + J1^T F (3.73), plus N(e) when ``nonlinear``."""
    psi_r = psi0 + nu_r[2] * t
    c, s = math.cos(psi_r), math.sin(psi_r)
    fx = c * f_global[0] + s * f_global[1]
    fy = -s * f_global[0] + c * f_global[1]
    out = matvec(A0, e) + d
    out[0] += fx
    out[1] += fy
    if nonlinear:
        out += remainder(nu_r, e, fx, fy)
    return out


_VEC, _MAT = "float64[::1]", "float64[:, ::1]"


# flow_mean and flow_cov have their one signature spelled out: their callers pass the flag
# both as a literal True and as a variable, which numba would otherwise type (and
# compile, with everything they call) twice
@njit(f"{_VEC}({_VEC}, float64, float64, {_VEC}, float64, {_MAT}, {_VEC}, {_VEC}, boolean)",
      cache=True)
def flow_mean(e: np.ndarray, t0: float, h: float, nu_r: np.ndarray, psi0: float,
              A0: np.ndarray, d: np.ndarray, f_global: np.ndarray, nonlinear: bool
              ) -> np.ndarray:
    """The mean error after time h (either sign) from maneuver time t0, by RK4."""
    n = max(1, math.ceil(abs(h) / RK4_STEP - 1e-9))
    dt = h / n
    t = t0
    for _ in range(n):
        k1 = _rate(e, t, nu_r, psi0, A0, d, f_global, nonlinear)
        k2 = _rate(e + 0.5 * dt * k1, t + 0.5 * dt, nu_r, psi0, A0, d, f_global, nonlinear)
        k3 = _rate(e + 0.5 * dt * k2, t + 0.5 * dt, nu_r, psi0, A0, d, f_global, nonlinear)
        k4 = _rate(e + dt * k3, t + dt, nu_r, psi0, A0, d, f_global, nonlinear)
        e = e + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        t += dt
    return e


@njit(cache=True)
def _lyapunov_rate(S: np.ndarray, A: np.ndarray, W: np.ndarray, noise: bool) -> np.ndarray:
    AS = matmul(A, S)
    n = S.shape[0]
    out = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            out[i, j] = AS[i, j] + AS[j, i] + (W[i, j] if noise else 0.0)
    return out


@njit(f"{_MAT}({_MAT}, {_MAT}, {_MAT}, float64, boolean)", cache=True)
def flow_cov(S: np.ndarray, A: np.ndarray, W: np.ndarray, h: float, noise: bool
             ) -> np.ndarray:
    """The covariance after time h (either sign) of e' = A e (+ w ~ N(0, W) when
    ``noise``), by RK4 on S' = A S + S A^T (+ W), (3.62)."""
    n = max(1, math.ceil(abs(h) / RK4_STEP - 1e-9))
    dt = h / n
    for _ in range(n):
        k1 = _lyapunov_rate(S, A, W, noise)
        k2 = _lyapunov_rate(S + 0.5 * dt * k1, A, W, noise)
        k3 = _lyapunov_rate(S + 0.5 * dt * k2, A, W, noise)
        k4 = _lyapunov_rate(S + dt * k3, A, W, noise)
        S = S + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return 0.5 * (S + S.T)


@njit(cache=True)
def reference_pose(start: np.ndarray, nu_r: np.ndarray, tau: float
                   ) -> tuple[float, float, float]:
    """Reference pose at maneuver time tau (3.20, 3.21)."""
    dx, dy, rt = displacement(nu_r, tau)
    c, s = math.cos(start[2]), math.sin(start[2])
    return start[0] + c * dx - s * dy, start[1] + s * dx + c * dy, start[2] + rt


@njit(cache=True)
def _criterion(mean: np.ndarray, start: np.ndarray, nu_r: np.ndarray, t: float,
               end: tuple[float, float, float], along_track: bool, rel: np.ndarray) -> float:
    """The vehicle's pose relative to the planned end pose into rel (3,) at maneuver time
    t with mean error ``mean``, and the criterion's value, >= 0 once it has fired: the
    along-track position (``along_track``) or the heading past the end heading in the turn's
    direction (``execution.finished``)."""
    rx, ry, rpsi = reference_pose(start, nu_r, t)
    c, s = math.cos(rpsi), math.sin(rpsi)
    dX = rx + c * mean[ALONG] - s * mean[CROSS] - end[0]
    dY = ry + s * mean[ALONG] + c * mean[CROSS] - end[1]
    ce, se = math.cos(end[2]), math.sin(end[2])
    rel[0] = ce * dX + se * dY
    rel[1] = -se * dX + ce * dY
    rel[2] = rpsi + mean[HEADING] - end[2]
    if along_track:
        return rel[0]
    return rel[2] if nu_r[2] >= 0.0 else -rel[2]


@njit(cache=True)
def switch(mean: np.ndarray, cov: np.ndarray, nu_r: np.ndarray, start: np.ndarray,
           duration: float, along_track: bool, A0: np.ndarray, d: np.ndarray,
           W: np.ndarray, f_global: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance at the moment the termination criterion fires (3.6.6).

    The executor (``execution.finished``) keeps tracking the maneuver's reference past its
    planned end, or has left it early, until the along-track position (``along_track``),
    or else the heading, relative to the planned end pose has reached it: armed from
    ARM_WINDOW_S (at most half the maneuver) before the planned end, ended by TIMEOUT_S
    (or the maneuver's duration) after it. The mean error is carried by the exact error
    dynamics, forward from the planned end until the criterion fires or backward to where
    it first held, in Runge-Kutta steps, the crossing placed by linear interpolation
    within the last; then the vehicle's pose is expressed relative to the end pose: on a
    turn the arc travelled during a late switch bends into cross-track error, which a
    linear map misses. (A Newton iteration on the switch time diverges where the error
    makes the vehicle back up, as after a reversal.) The covariance is carried over the
    shift by the dynamics linearised at the leg's end mean (transport only when the switch
    is early), then mapped by the criterion (``error_stats.termination_map``): a run that
    is behind by x ends x / u later, while its pose moves at its velocity relative to the
    end pose. A covariance larger than 6x6 carries constant states beyond the error's six
    (the gate memory of ``gate_kernel.gated_leg``): their cross-covariance goes through
    the same maps.
    """
    n = cov.shape[0]
    index = ALONG if along_track else HEADING
    end = reference_pose(start, nu_r, duration)
    rel = np.zeros(3)
    start_mean = mean.copy()
    t = duration
    value = _criterion(mean, start, nu_r, t, end, along_track, rel)
    direction = -1.0 if value >= 0.0 else 1.0
    limit = (duration - min(0.5 * duration, ARM_WINDOW_S) if value >= 0.0
             else duration + max(TIMEOUT_S, duration))
    while direction * (limit - t) > 1e-12:
        dt = direction * min(RK4_STEP, abs(limit - t))
        nxt = flow_mean(mean, t, dt, nu_r, start[2], A0, d, f_global, True)
        v_next = _criterion(nxt, start, nu_r, t + dt, end, along_track, rel)
        if (v_next < 0.0) if direction < 0.0 else (v_next >= 0.0):
            frac = value / (value - v_next)
            mean = flow_mean(mean, t, frac * dt, nu_r, start[2], A0, d, f_global, True)
            t += frac * dt
            break
        mean, t, value = nxt, t + dt, v_next
    shift = t - duration
    _criterion(mean, start, nu_r, t, end, along_track, rel)
    out = mean.copy()
    out[3], out[4], out[5] = rel[0], rel[1], rel[2]
    out[index] = 0.0
    if abs(shift) > 1e-9:
        ce, se = math.cos(end[2]), math.sin(end[2])
        fx = ce * f_global[0] + se * f_global[1]
        fy = -se * f_global[0] + ce * f_global[1]
        A = embed(jacobian(A0, nu_r, start_mean, fx, fy), n, 0.0)
        cov = flow_cov(cov, A, embed(W, n, 0.0), shift, shift > 0)
    # The transported errors are in the reference frame at T + shift, turned by r_r shift
    # from the end pose's frame, in which the criterion is tested and the next maneuver
    # starts; there the vehicle moves at its velocity turned by its heading relative to it.
    M = np.eye(6)
    c, s = math.cos(nu_r[2] * shift), math.sin(nu_r[2] * shift)
    M[ALONG, ALONG], M[ALONG, CROSS], M[CROSS, ALONG], M[CROSS, CROSS] = c, -s, s, c
    u, v, r = nu_r[0] + mean[0], nu_r[1] + mean[1], nu_r[2] + mean[2]
    ch, sh = math.cos(rel[2]), math.sin(rel[2])
    vel = np.array([ch * u - sh * v, sh * u + ch * v, r])
    rate = vel[0] if along_track else vel[2]
    if abs(rate) > 1e-9:
        T = np.eye(6)
        for i in range(3):
            T[3 + i, index] -= vel[i] / rate
        M = matmul(T, M)
    return out, sandwich(embed(M, n, 1.0), cov)


@njit(cache=True)
def embed(A: np.ndarray, n: int, diagonal: float) -> np.ndarray:
    """A (6, 6) in the top-left block of an (n, n) matrix with ``diagonal`` beyond it."""
    out = np.zeros((n, n))
    for a in range(n):
        out[a, a] = diagonal
    for a in range(6):
        for b in range(6):
            out[a, b] = A[a, b]
    return out
