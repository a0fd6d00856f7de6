"""Algorithm 7 on one maneuver, compiled: the planner's inner loop (thesis 3.7.8, 3.8).

The planner predicts every candidate leg (Algorithm 5 with the gates of Algorithm 7) and
nothing else costs as much: a 5 s leg is about ten propagation steps, a risk estimate at
each and two or three gates, each gate a nearest-point query of the hull against every
obstacle and a truncated-normal update per constraint. In numpy and shapely each of those
is a few small-array calls whose overhead is the whole cost, so ``gated_leg`` runs the
leg's sample loop in one numba function: the mean by the exponential midpoint rule and the
covariance through the trim's cached propagators (``linearize="mean-path"`` of
``error_stats.predict_leg``, whose propagators the caller passes in), the peak-risk gate
placement of ``collision.leg_with_gates`` and the hull constraints and gate update of
(3.136)-(3.144), with the geometry of ``algorithms.hull_geometry``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from algorithms.error_flow import flow_cov, flow_mean, reference_pose, remainder, switch
from algorithms.hull_geometry import hull_nearest, point_nearest
from algorithms.small_linalg import matvec, sandwich

ALONG, CROSS, HEADING = 3, 4, 5
MIN_GATE_VARIANCE = 1e-12
"""Gate variance (m^2) below which the error is treated as deterministic."""
REACH_SD = 8.0
"""Constraints farther than this many sd of their output from the mean are not gated: they
would clear with probability 1 - 6e-16."""
IMPLIED_CORRELATION = 0.99
"""Correlation of two gate outputs above which the farther constraint is left out."""
RELINEARIZE_HEADING = 0.01
RELINEARIZE_SPEED = 0.002
"""Mean heading (rad) and surge/sway (m/s) errors above which the mean is propagated by the
midpoint rule on the exact error dynamics (``error_stats._step``)."""

OK, STOPPED, NONFINITE = 0, 1, 2
"""``gated_leg`` status: leg complete; log P(no hit) fell below the floor; the prediction
is not finite (the plan leaves the model's domain)."""

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


@njit(cache=True)
def _ndtr(x: float) -> float:
    """Standard normal CDF."""
    return 0.5 * math.erfc(-x / math.sqrt(2.0))


@njit(cache=True)
def _log_ndtr(x: float) -> float:
    """log of the standard normal CDF, stable far into the lower tail (asymptotic series
    below -30, where its truncation error is under 1e-12 relative)."""
    if x > -30.0:
        return math.log(0.5 * math.erfc(-x / math.sqrt(2.0)))
    z = 1.0 / (x * x)
    series = 1.0 - z * (1.0 - 3.0 * z * (1.0 - 5.0 * z * (1.0 - 7.0 * z)))
    return -0.5 * x * x - _LOG_SQRT_2PI - math.log(-x) + math.log(series)


@njit(cache=True)
def gate_update(mean: np.ndarray, cov: np.ndarray, h: np.ndarray, limit: float) -> float:
    """One gate of Algorithm 7 (steps 8-12), in place: the probability of clearing
    h . e < limit, and mean and cov replaced by the moments of the surviving (truncated)
    normal (3.136)-(3.139), ``collision.truncated_moments`` in closed form.

    mean (6,) and cov (6, 6) are the reference-local error e0; the run hits when the output
    y = h . e0 >= ``limit``. With h the unit vector toward the obstacle in the reference
    frame's [along, cross] entries this is the rotation J_d of (3.143); a heading entry adds
    the hull point's swing with the heading error. A (nearly) deterministic output passes
    or hits with certainty and leaves the distribution as it is.
    """
    n = mean.shape[0]
    Sh = matvec(cov, h)
    ybar = 0.0
    V = 0.0
    for i in range(n):
        ybar += h[i] * mean[i]
        V += h[i] * Sh[i]
    if V <= MIN_GATE_VARIANCE:
        return 1.0 if ybar < limit else 0.0
    sd = math.sqrt(V)
    alpha = (limit - ybar) / sd
    p_clear = _ndtr(alpha)
    lam = math.exp(-0.5 * alpha * alpha - _LOG_SQRT_2PI - _log_ndtr(alpha))
    y_d = ybar - sd * lam
    V_d = V * max(1.0 - alpha * lam - lam * lam, 0.0)
    shift = (y_d - ybar) / V
    scale = (V_d - V) / (V * V)
    for i in range(n):
        mean[i] += Sh[i] * shift
    for i in range(n):
        for j in range(i, n):
            c = 0.5 * (cov[i, j] + cov[j, i]) + scale * Sh[i] * Sh[j]
            cov[i, j] = c
            cov[j, i] = c
    return p_clear


@njit(cache=True)
def _hull_corners(x: float, y: float, psi: float, hx: float, hy: float,
                  out: np.ndarray) -> None:
    """Hull corners (4, 2) at pose (x, y, psi), in ``obstacles.Footprint.corners``' order."""
    c, s = math.cos(psi), math.sin(psi)
    lx = (hx, -hx, -hx, hx)
    ly = (hy, hy, -hy, -hy)
    for i in range(4):
        out[i, 0] = x + lx[i] * c - ly[i] * s
        out[i, 1] = y + lx[i] * s + ly[i] * c


@njit(cache=True)
def _constraint_row(c: float, s: float, ux: float, uy: float, ax: float, ay: float,
                    row: np.ndarray) -> None:
    """Gate output h (6,) of a hull point at arm (ax, ay) from the hull centre moving
    toward an obstacle along unit u: u rotated into the reference frame (heading with
    cos c, sin s; J_d of 3.143) and the point's swing with the heading error."""
    for i in range(6):
        row[i] = 0.0
    row[ALONG] = c * ux + s * uy
    row[CROSS] = -s * ux + c * uy
    row[HEADING] = uy * ax - ux * ay


@njit(cache=True)
def hull_rows(x: float, y: float, psi: float, c: float, s: float, hx: float, hy: float,
              edges: np.ndarray, starts: np.ndarray, only: np.ndarray,
              h_out: np.ndarray, d_out: np.ndarray) -> int:
    """Constraint rows of the hull at pose (x, y, psi) against the obstacles flagged in
    ``only``: per obstacle, its nearest hull point, then each corner (rows obstacle by
    obstacle, 5 each), with the reference frame's cos c and sin s. Fills h_out (n, 6) and
    the distances d_out (n,); returns n."""
    k = starts.shape[0] - 1
    corners = np.empty((4, 2))
    _hull_corners(x, y, psi, hx, hy, corners)
    dist = np.empty(k)
    p = np.empty((k, 2))
    q = np.empty((k, 2))
    hull_nearest(corners, edges, starts, dist, p, q)
    cdist = np.empty((4, k))
    cq = np.empty((4, k, 2))
    for j in range(4):
        point_nearest(corners[j, 0], corners[j, 1], edges, starts, cdist[j], cq[j])
    n = 0
    for i in range(k):
        if not only[i]:
            continue
        for j in range(5):
            if j == 0:
                px, py, qx, qy, d = p[i, 0], p[i, 1], q[i, 0], q[i, 1], dist[i]
            else:
                px, py = corners[j - 1, 0], corners[j - 1, 1]
                qx, qy, d = cq[j - 1, i, 0], cq[j - 1, i, 1], cdist[j - 1, i]
            ux = (qx - px) / d if d > 0.0 else 0.0
            uy = (qy - py) / d if d > 0.0 else 0.0
            _constraint_row(c, s, ux, uy, px - x, py - y, h_out[n])
            d_out[n] = d
            n += 1
    return n


@njit(cache=True)
def nominal_risk(pose: np.ndarray, mean: np.ndarray, cov: np.ndarray, hx: float, hy: float,
                 edges: np.ndarray, starts: np.ndarray) -> float:
    """The largest single-constraint hit probability with the hull at the nominal pose
    (constraints linearised at the reference): the peak detector of ``gated_leg``."""
    k = starts.shape[0] - 1
    h = np.empty((5 * k, 6))
    d = np.empty(5 * k)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    n = hull_rows(pose[0], pose[1], pose[2], c, s, hx, hy, edges, starts,
                  np.ones(k, dtype=np.bool_), h, d)
    z_min = math.inf
    for r in range(n):
        Sh = matvec(cov, h[r])
        V = 0.0
        y = 0.0
        for i in range(6):
            V += h[r, i] * Sh[i]
            y += h[r, i] * mean[i]
        z = (d[r] - y) / math.sqrt(max(V, MIN_GATE_VARIANCE))
        z_min = min(z_min, z)
    return _ndtr(-z_min)


@njit(cache=True)
def hull_gates(ref: np.ndarray, mean: np.ndarray, cov: np.ndarray, hx: float, hy: float,
               edges: np.ndarray, starts: np.ndarray, h_out: np.ndarray,
               limit_out: np.ndarray) -> int:
    """The gate outputs h (n, 6) and limits (n,) at one gate, hull at the mean pose, the
    hull hitting when h . e0 >= limit for any row (3.143, step 8); see
    Returns n.

    With the hull at the mean pose, a hull point p at distance d from an obstacle, along
    the unit vector u toward the obstacle's nearest point, moves toward it by
    u . (R(psi_r) [x_e0, y_e0]) + psi_e0 (u x (p - centre)) to first order. Obstacles
    beyond REACH_SD sd of the hull's spread are left out, and so is a constraint whose
    output correlates above IMPLIED_CORRELATION with a nearer one's, which it would only
    count twice.
    """
    k = starts.shape[0] - 1
    c, s = math.cos(ref[2]), math.sin(ref[2])
    ex, ey = mean[ALONG], mean[CROSS]
    x = ref[0] + (c * ex - s * ey)
    y = ref[1] + (s * ex + c * ey)
    psi = ref[2] + mean[HEADING]
    half_diagonal = math.hypot(hx, hy)
    sxx, sxy, syy = cov[ALONG, ALONG], cov[CROSS, ALONG], cov[CROSS, CROSS]
    lam = 0.5 * (sxx + syy) + math.hypot(0.5 * (sxx - syy), sxy)
    reach = REACH_SD * (math.sqrt(max(lam, 0.0))
                        + half_diagonal * math.sqrt(max(cov[HEADING, HEADING], 0.0)))
    centre = np.empty(k)
    q = np.empty((k, 2))
    point_nearest(x, y, edges, starts, centre, q)
    if k == 0 or centre.min() > reach + half_diagonal:
        return 0
    corners = np.empty((4, 2))
    _hull_corners(x, y, psi, hx, hy, corners)
    dist = np.empty(k)
    p = np.empty((k, 2))
    hull_nearest(corners, edges, starts, dist, p, q)
    near = dist <= reach
    if not near.any():
        return 0
    h = np.empty((5 * k, 6))
    d = np.empty(5 * k)
    n = hull_rows(x, y, psi, c, s, hx, hy, edges, starts, near, h, d)
    # rows ordered nearest hull points first, then the corners obstacle by obstacle, then
    # by distance (a stable insertion sort: the ties keep that order)
    n_near = n // 5
    order = np.empty(n, dtype=np.int64)
    for i in range(n_near):
        order[i] = 5 * i
        for j in range(4):
            order[n_near + 4 * i + j] = 5 * i + 1 + j
    for a in range(1, n):
        r = order[a]
        b = a
        while b > 0 and d[order[b - 1]] > d[r]:
            order[b] = order[b - 1]
            b -= 1
        order[b] = r
    hS = np.zeros((n, 6))  # h cov
    V = np.empty(n)
    for r in range(n):
        for k in range(6):
            for j in range(6):
                hS[r, j] += h[r, k] * cov[k, j]
        V[r] = _dot(hS[r], h[r])
    kept = 0
    keep = np.empty(n, dtype=np.int64)
    for idx in range(n):
        i = order[idx]
        if d[i] > REACH_SD * math.sqrt(max(V[i], 0.0)):
            continue
        implied = False
        for a in range(kept):
            j = keep[a]
            if _dot(hS[i], h[j]) > IMPLIED_CORRELATION * math.sqrt(max(V[i] * V[j], 0.0)):
                implied = True
        if not implied:
            keep[kept] = i
            kept += 1
    for a in range(kept):
        i = keep[a]
        # element by element here and below: assigning an array to a row compiles
        # numba's shape-mismatch error message, string formatting and all
        for j in range(6):
            h_out[a, j] = h[i, j]
        limit_out[a] = _dot(h[i], mean) + d[i]
    return kept


@njit(cache=True)
def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """a . b of two (n,) rows."""
    acc = 0.0
    for i in range(a.shape[0]):
        acc += a[i] * b[i]
    return acc


@njit(cache=True)
def leg_samples(start_time: float, duration: float, dt_obs: float, step: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """Sample times every ``step`` from the start of a leg that starts at plan time
    ``start_time``, and each sample's gate window: the index j of the plan-time window
    [j dt_obs, (j + 1) dt_obs) it falls in. Each window gets one gate in each leg it
    spans; every step is ``step`` long but the leg's last."""
    n = max(0, math.ceil((duration - 1e-9) / step))
    taus = np.empty(n)
    window = np.empty(n, dtype=np.int64)
    for i in range(n):
        taus[i] = i * step
        window[i] = math.floor((start_time + taus[i]) / dt_obs + 1e-9)
    return taus, window


@njit(cache=True)
def gated_leg(
    mean_in: np.ndarray, cov_in: np.ndarray, prev_nu: np.ndarray, nu_r: np.ndarray,
    start: np.ndarray, duration: float, start_time: float, dt_obs: float, full: float,
    termination: int, f_global: np.ndarray, A0: np.ndarray, d_trim: np.ndarray,
    W: np.ndarray, M: np.ndarray, Phi: np.ndarray, Qd: np.ndarray, I_half: np.ndarray,
    G_half: np.ndarray, I_full: np.ndarray, G_full: np.ndarray, hx: float, hy: float,
    edges: np.ndarray, starts: np.ndarray, stop_below: float, out_mean: np.ndarray,
    out_cov: np.ndarray,
) -> tuple[int, float, np.ndarray, np.ndarray]:
    """One leg of Algorithm 7 (``collision.leg_with_gates``), from the previous leg's end.

    The mean jumps by the change of reference velocity from prev_nu (3.75). Samples every
    ``full`` seconds from the leg's start (``leg_samples``), each followed by a step to the
    next. A whole step goes through the trim's propagators over ``full``: M (13x13 linear
    mean with the rotating force, 3.74), Phi and Qd of the covariance (3.62), and the
    integrators (e^{A0 h}, int e^{A0 s} ds) of half and whole steps for the midpoint rule;
    the leg's last, shorter step through ``error_flow``'s Runge-Kutta flows of the same
    dynamics. Each gate window is gated once, at the first sample where the nominal risk
    falls (just past its peak) or at its last sample. The termination criterion
    (``termination``: ALONG, HEADING or -1 for none) closes the leg (``error_flow.switch``).
    Writes the samples' mean and covariance (before any gate) into out_mean and out_cov
    and returns (status, log P(no hit), mean, cov) at the leg's end.
    """
    taus, window = leg_samples(start_time, duration, dt_obs, full)
    mean = mean_in.copy()
    for i in range(3):
        mean[i] -= nu_r[i] - prev_nu[i]
    cov = cov_in.copy()
    S = taus.shape[0]
    k = starts.shape[0] - 1
    log_clear = 0.0
    gated = -1
    last_risk = -1.0
    h_rows = np.empty((5 * max(k, 1), 6))
    limits = np.empty(5 * max(k, 1))
    z = np.zeros(13)
    z[6] = 1.0
    fx, fy = f_global[0], f_global[1]
    pose = np.empty(3)
    for j in range(S):
        for a in range(6):
            out_mean[j, a] = mean[a]
            for b in range(6):
                out_cov[j, a, b] = cov[a, b]
        tau = taus[j]
        w = window[j]
        if k > 0 and gated != w:
            if j == 0 or window[j - 1] != w:
                last_risk = -1.0
            last = j + 1 == S or window[j + 1] != w
            gate_now = last
            pose[0], pose[1], pose[2] = reference_pose(start, nu_r, tau)
            if not last:
                risk = nominal_risk(pose, mean, cov, hx, hy, edges, starts)
                if risk < last_risk:
                    gate_now = True
                else:
                    last_risk = risk
            if gate_now:
                gated = w
                n = hull_gates(pose, mean, cov, hx, hy, edges, starts, h_rows, limits)
                for r in range(n):
                    p = gate_update(mean, cov, h_rows[r], limits[r])
                    log_clear += math.log(max(p, 1e-300))
                if log_clear < stop_below:
                    return STOPPED, log_clear, mean, cov
        h = (taus[j + 1] if j + 1 < S else duration) - tau
        large = abs(mean[HEADING]) > RELINEARIZE_HEADING or max(
            abs(mean[0]), abs(mean[1])) > RELINEARIZE_SPEED
        if abs(h - full) > 1e-12:
            mean = flow_mean(mean, tau, h, nu_r, start[2], A0, d_trim, f_global, large)
            cov = flow_cov(cov, A0, W, h, True)
            continue
        if large:
            psi_mid = start[2] + nu_r[2] * (tau + 0.5 * h)
            c, s = math.cos(psi_mid), math.sin(psi_mid)
            f0, f1 = c * fx + s * fy, -s * fx + c * fy
            forcing = d_trim.copy()
            forcing[0] += f0
            forcing[1] += f1
            e_mid = matvec(I_half, mean) + matvec(G_half, forcing + remainder(nu_r, mean, f0, f1))
            mean = matvec(I_full, mean) + matvec(G_full, forcing + remainder(nu_r, e_mid, f0,
                                                                                f1))
        else:
            psi = start[2] + nu_r[2] * tau
            c, s = math.cos(psi), math.sin(psi)
            z[:6] = mean
            z[7] = c * fx + s * fy
            z[8] = -s * fx + c * fy
            mean = matvec(M, z)[:6]
        cov = sandwich(Phi, cov) + Qd
    if termination >= 0:
        mean, cov = switch(mean, cov, nu_r, start, duration, termination == ALONG, A0, d_trim,
                           W, f_global)
    if not (math.isfinite(log_clear) and np.all(np.isfinite(mean))
            and np.all(np.isfinite(cov))):
        return NONFINITE, log_clear, mean, cov
    return OK, log_clear, mean, cov
