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

from algorithms.error_flow import embed, flow_cov, flow_mean, reference_pose, remainder, switch
from algorithms.hull_geometry import hull_nearest, point_nearest
from algorithms.small_linalg import matvec, sandwich

ALONG, CROSS, HEADING = 3, 4, 5
MIN_GATE_VARIANCE = 1e-12
"""Gate variance (m^2) below which the error is treated as deterministic."""
REACH_SD = 8.0
"""Constraints farther than this many sd of their output from the mean are not gated: they
would clear with probability 1 - 6e-16."""
DESIGN_POINT_ITERATIONS = 6
DESIGN_POINT_TOLERANCE = 1e-3
DESIGN_POINT_MAX_HEADING = 0.6
"""``design_point_row``'s iterations, the heading step (rad) they must end within, and
the largest heading (rad) of a design point: a constraint whose iteration goes farther
(one many sd away, where it need not converge) or does not settle keeps its row at the
mean."""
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


# Gauss-Legendre nodes (negative half) and weights of orders 6, 12 and 20 (Genz 2004)
_GL_X = np.array([
    [-0.9324695142031522, -0.6612093864662647, -0.2386191860831970, 0.0, 0.0, 0.0, 0.0,
     0.0, 0.0, 0.0],
    [-0.9815606342467191, -0.9041172563704750, -0.7699026741943050, -0.5873179542866171,
     -0.3678314989981802, -0.1252334085114692, 0.0, 0.0, 0.0, 0.0],
    [-0.9931285991850949, -0.9639719272779138, -0.9122344282513259, -0.8391169718222188,
     -0.7463319064601508, -0.6360536807265150, -0.5108670019508271, -0.3737060887154196,
     -0.2277858511416451, -0.07652652113349733]])
_GL_W = np.array([
    [0.1713244923791705, 0.3607615730481384, 0.4679139345726904, 0.0, 0.0, 0.0, 0.0, 0.0,
     0.0, 0.0],
    [0.04717533638651177, 0.1069393259953183, 0.1600783285433464, 0.2031674267230659,
     0.2334925365383547, 0.2491470458134029, 0.0, 0.0, 0.0, 0.0],
    [0.01761400713915212, 0.04060142980038694, 0.06267204833410906, 0.08327674157670475,
     0.1019301198172404, 0.1181945319615184, 0.1316886384491766, 0.1420961093183821,
     0.1491729864726037, 0.1527533871307259]])


@njit(cache=True)
def bvn_upper(h: float, k: float, r: float) -> float:
    """P(X > h, Y > k) for a standard bivariate normal of correlation r: Genz's BVNU
    (A. Genz, "Numerical computation of rectangular bivariate and trivariate normal and t
    probabilities", Statistics and Computing 14, 2004), Drezner and Wesolowsky's method
    with 6-, 12- or 20-point Gauss-Legendre rules by |r|, accurate to about 1e-15."""
    two_pi = 2.0 * math.pi
    a_r = abs(r)
    if a_r < 0.3:
        ng, lg = 0, 3
    elif a_r < 0.75:
        ng, lg = 1, 6
    else:
        ng, lg = 2, 10
    hk = h * k
    bvn = 0.0
    if a_r < 0.925:
        hs = 0.5 * (h * h + k * k)
        asr = math.asin(r)
        for i in range(lg):
            for sign in (1.0, -1.0):
                sn = math.sin(0.5 * asr * (sign * _GL_X[ng, i] + 1.0))
                bvn += _GL_W[ng, i] * math.exp((sn * hk - hs) / (1.0 - sn * sn))
        return bvn * asr / (2.0 * two_pi) + _ndtr(-h) * _ndtr(-k)
    if r < 0.0:
        k = -k
        hk = -hk
    if a_r < 1.0:
        a_s = (1.0 - r) * (1.0 + r)
        a = math.sqrt(a_s)
        bs = (h - k) ** 2
        c = (4.0 - hk) / 8.0
        d = (12.0 - hk) / 16.0
        bvn = a * math.exp(-0.5 * (bs / a_s + hk)) * (
            1.0 - c * (bs - a_s) * (1.0 - d * bs / 5.0) / 3.0 + c * d * a_s * a_s / 5.0)
        if hk > -160.0:
            b = math.sqrt(bs)
            bvn -= (math.exp(-0.5 * hk) * math.sqrt(two_pi) * _ndtr(-b / a) * b
                    * (1.0 - c * bs * (1.0 - d * bs / 5.0) / 3.0))
        a *= 0.5
        for i in range(lg):
            for sign in (1.0, -1.0):
                xs = (a * (sign * _GL_X[ng, i] + 1.0)) ** 2
                rs = math.sqrt(1.0 - xs)
                exponent = -0.5 * (bs / xs + hk)
                if exponent > -100.0:
                    bvn += a * _GL_W[ng, i] * math.exp(exponent) * (
                        math.exp(-hk * (1.0 - rs) / (2.0 * (1.0 + rs))) / rs
                        - (1.0 + c * xs * (1.0 + d * xs)))
        bvn = -bvn / two_pi
    if r > 0.0:
        return max(bvn + _ndtr(-max(h, k)), 0.0)
    bvn = -bvn
    if k > h:
        bvn += _ndtr(k) - _ndtr(h) if h < 0.0 else _ndtr(-h) - _ndtr(-k)
    return max(bvn, 0.0)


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
def conditioned_hit(memory_mean: np.ndarray, memory_cov: np.ndarray,
                    memory_limit: np.ndarray, h: np.ndarray, limit: float) -> float:
    """P(h . e0 >= limit | the previous gate cleared), or -1 where the memory gives no
    condition.

    The memory (``gate_memory``) is the joint normal, under the prediction without any
    gate's cut, of the error e0 now and the previous gate's outputs y_j: its first six
    entries e0, then the y_j with their limits ``memory_limit``. The output y = h . e0 is
    conditioned on the y_j it is the most correlated with:
    P(y >= limit, y_j < limit_j) / P(y_j < limit_j), a bivariate normal (``bvn_upper``),
    the Markov approximation of the first passage across the gates. The thesis's (3.144)
    takes y's marginal under the cut distribution instead, each cut replaced by the
    normal of its moments, whose tail beyond the last limit the next gate counts again
    (issue 16): on trim b's linear error model past a wall the product of these
    conditionals is 1.01-1.08x a Monte Carlo's first-passage probability at any gate
    spacing from 0.5 s to 3 s and risks of 1-36%, (3.144) 1.1-3.9x (and conditioning
    under the cut distribution 0.6-0.97x: its normal has too little mass just inside the
    limit), tests/algorithms/test_gate_conditioning.py.
    """
    n = memory_mean.shape[0]
    Sh = np.zeros(n)
    for i in range(n):
        for a in range(6):
            Sh[i] += memory_cov[i, a] * h[a]
    V = 0.0
    ybar = 0.0
    for a in range(6):
        V += h[a] * Sh[a]
        ybar += h[a] * memory_mean[a]
    if V <= MIN_GATE_VARIANCE:
        return -1.0
    best = -1
    rho = -math.inf
    for j in range(n - 6):
        Vj = memory_cov[6 + j, 6 + j]
        if Vj > MIN_GATE_VARIANCE and Sh[6 + j] / math.sqrt(V * Vj) > rho:
            best, rho = j, Sh[6 + j] / math.sqrt(V * Vj)
    if best < 0:
        return -1.0
    alpha_j = (memory_limit[best] - memory_mean[6 + best]) / math.sqrt(memory_cov[6 + best,
                                                                               6 + best])
    p_prev = _ndtr(alpha_j)
    if p_prev < 1e-12:  # the previous gate all but surely hit: no condition to speak of
        return -1.0
    alpha = (limit - ybar) / math.sqrt(V)
    rho = min(max(rho, -1.0), 1.0)
    return min(bvn_upper(alpha, -alpha_j, -rho) / p_prev, 1.0)


@njit(cache=True)
def gate_memory(mean: np.ndarray, cov: np.ndarray, h: np.ndarray, limits: np.ndarray,
                n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The memory a gate leaves (``conditioned_hit``): the joint normal of e0 ~ N(mean, cov),
    the error without any cut, and the gate's outputs y_r = h[r] . e0 (r < n), with their
    limits."""
    size = 6 + n
    m = np.zeros(size)
    S = np.zeros((size, size))
    for a in range(6):
        m[a] = mean[a]
        for b in range(6):
            S[a, b] = cov[a, b]
    for r in range(n):
        Sh = matvec(cov, h[r])
        m[6 + r] = _dot(h[r], mean)
        for a in range(6):
            S[a, 6 + r] = Sh[a]
            S[6 + r, a] = Sh[a]
        for q in range(n):
            S[6 + r, 6 + q] = _dot(h[q], Sh)
    return m, S, limits[:n].copy()


@njit(cache=True)
def gate(mean: np.ndarray, cov: np.ndarray, memory_mean: np.ndarray,
         memory_cov: np.ndarray, memory_limit: np.ndarray, h: np.ndarray,
         limits: np.ndarray, n: int, condition: bool
         ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """One gate of Algorithm 7 with the n outputs h[:n] and their limits: mean and cov cut
    in place by each in turn (``gate_update``); returns log P(clearing it) and the memory
    it leaves (``gate_memory`` of the memory's uncut error, or of (mean, cov) at the
    first gate, before which nothing was cut).

    With ``condition`` and a memory of a previous gate, each output's hit probability is
    ``conditioned_hit``'s, and the memory is cut by the same outputs in turn (the outputs
    of one gate are counted each given the ones before it); otherwise it is the output's
    marginal under the cut distribution, (3.144). A gate without outputs leaves the
    memory as it is.
    """
    log_clear = 0.0
    new_mean, new_cov, new_limit = memory_mean, memory_cov, memory_limit
    if n > 0 and condition:
        if memory_mean.shape[0] > 6:
            new_mean, new_cov, new_limit = gate_memory(memory_mean[:6].copy(),
                                                       memory_cov[:6, :6].copy(), h, limits, n)
        else:
            new_mean, new_cov, new_limit = gate_memory(mean, cov, h, limits, n)
    h_mem = np.zeros(memory_mean.shape[0])
    for r in range(n):
        p_hit = -1.0
        if condition and memory_mean.shape[0] > 6:
            p_hit = conditioned_hit(memory_mean, memory_cov, memory_limit, h[r], limits[r])
            h_mem[:6] = h[r]
            gate_update(memory_mean, memory_cov, h_mem, limits[r])
        p = gate_update(mean, cov, h[r], limits[r])
        if 0.0 <= p_hit < 1.0:
            log_clear += math.log1p(-p_hit)  # accurate for a small p_hit
        else:
            log_clear += math.log(max(0.0 if p_hit >= 1.0 else p, 1e-300))
    return log_clear, new_mean, new_cov, new_limit


@njit(cache=True)
def step_memory(S: np.ndarray, Phi: np.ndarray, Qd: np.ndarray) -> np.ndarray:
    """The memory's covariance over one whole step: e0 through (Phi, Qd) of (3.62), the
    past outputs constant (their cross-covariance through Phi)."""
    n = S.shape[0]
    out = S.copy()
    P = sandwich(Phi, S[:6, :6])
    for a in range(6):
        for b in range(6):
            out[a, b] = P[a, b] + Qd[a, b]
        for j in range(6, n):
            acc = 0.0
            for c in range(6):
                acc += Phi[a, c] * S[c, j]
            out[a, j] = acc
            out[j, a] = acc
    return out


NO_MEMORY = np.zeros((6, 8))
"""A ``gated_leg`` memory without a previous gate (the start of a plan): packed as
``pack_memory`` does."""


@njit(cache=True)
def pack_memory(mean: np.ndarray, cov: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """The memory as one array (n, n + 2): covariance, mean, then the limits in rows 6.."""
    n = mean.shape[0]
    out = np.zeros((n, n + 2))
    for a in range(n):
        for b in range(n):
            out[a, b] = cov[a, b]
        out[a, n] = mean[a]
    for j in range(n - 6):
        out[6 + j, n + 1] = limits[j]
    return out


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
              h_out: np.ndarray, d_out: np.ndarray, bend_out: np.ndarray) -> int:
    """Constraint rows of the hull at pose (x, y, psi) against the obstacles flagged in
    ``only``: per obstacle, its nearest hull point, then each corner (rows obstacle by
    obstacle, 5 each), with the reference frame's cos c and sin s. Fills h_out (n, 6), the
    distances d_out (n,) and bend_out (n,), u . (p - centre) of each hull point p: turned
    by a heading error psi a corner moves toward the obstacle by h[HEADING] sin psi +
    bend (cos psi - 1), of which the row keeps the first order (NaN for a nearest point
    along an edge, which slides toward a corner as the hull turns); returns n."""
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
            bend_out[n] = ux * (px - x) + uy * (py - y)
            if j == 0:  # a point along an edge slides as the hull turns: no bend to it
                corner = False
                for c_i in range(4):
                    if abs(px - corners[c_i, 0]) + abs(py - corners[c_i, 1]) < 1e-9:
                        corner = True
                if not corner:
                    bend_out[n] = math.nan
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
                  np.ones(k, dtype=np.bool_), h, d, np.empty(5 * k))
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
               limit_out: np.ndarray, curved: bool) -> int:
    """The gate outputs h (n, 6) and limits (n,) at one gate, hull at the mean pose, the
    hull hitting when h . e0 >= limit for any row (3.143, step 8). Returns n.

    With the hull at the mean pose, a hull point p at distance d from an obstacle, along
    the unit vector u toward the obstacle's nearest point, moves toward it by
    u . (R(psi_r) [x_e0, y_e0]) + psi_e0 (u x (p - centre)) to first order. Obstacles
    beyond REACH_SD sd of the hull's spread are left out, and so is a constraint whose
    output correlates above IMPLIED_CORRELATION with a nearer one's, which it would only
    count twice. ``curved`` linearises each kept constraint at its design point
    (``design_point_row``) instead of at the mean.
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
    bend = np.empty(5 * k)
    n = hull_rows(x, y, psi, c, s, hx, hy, edges, starts, near, h, d, bend)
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
        if curved and math.isfinite(bend[i]):
            h_out[a, HEADING], reach_d = design_point_row(h[i], bend[i], d[i], cov)
        else:
            reach_d = d[i]
        limit_out[a] = _dot(h_out[a], mean) + reach_d
    return kept


@njit(cache=True)
def design_point_row(h: np.ndarray, bend: float, d: float, cov: np.ndarray
                     ) -> tuple[float, float]:
    """The hull point's constraint linearised where a hit is likeliest, not at the mean:
    its heading slope and distance there (the first-order reliability method's design
    point, by the Hasofer-Lind-Rackwitz-Fiessler iteration).

    In deviations from the mean the point reaches the obstacle when
    z + A sin psi + bend (cos psi - 1) >= d, z the row's position part and A its heading
    entry (``hull_rows``). The row at the mean keeps A psi, which overstates the reach of
    the large heading errors that make the hits of a wall passed 2 sd or more away:
    the tangent at the design point psi* (the most likely psi on the limit surface)
    replaces it, its slope A cos psi* - bend sin psi* and its distance moved by what the
    curve gives there (within 0.3% of the exact probability where the row at the mean
    is 3-31% over: tests/algorithms/test_gate_conditioning.py).
    """
    Sz = matvec(cov, h)
    A = h[HEADING]
    Vpsi = cov[HEADING, HEADING]
    c_zpsi = Sz[HEADING] - A * Vpsi
    Vz = _dot(h, Sz) - 2.0 * A * Sz[HEADING] + A * A * Vpsi
    slope, dist, psi = A, d, 0.0
    for _ in range(DESIGN_POINT_ITERATIONS):
        V = Vz + 2.0 * slope * c_zpsi + slope * slope * Vpsi
        if V <= MIN_GATE_VARIANCE:
            return A, d
        last = psi
        psi = (c_zpsi + slope * Vpsi) / V * dist
        if abs(psi) > DESIGN_POINT_MAX_HEADING:
            return A, d
        slope = A * math.cos(psi) - bend * math.sin(psi)
        dist = d - A * math.sin(psi) - bend * (math.cos(psi) - 1.0) + slope * psi
    if abs(psi - last) > DESIGN_POINT_TOLERANCE:
        return A, d
    return slope, dist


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
def _advance_mean(mean: np.ndarray, tau: float, h: float, full: float, nu_r: np.ndarray,
                  start: np.ndarray, A0: np.ndarray, d_trim: np.ndarray,
                  f_global: np.ndarray, M: np.ndarray, I_half: np.ndarray,
                  G_half: np.ndarray, I_full: np.ndarray, G_full: np.ndarray) -> np.ndarray:
    """The mean error after a step h from maneuver time tau (see ``gated_leg``)."""
    large = abs(mean[HEADING]) > RELINEARIZE_HEADING or max(
        abs(mean[0]), abs(mean[1])) > RELINEARIZE_SPEED
    if abs(h - full) > 1e-12:
        return flow_mean(mean, tau, h, nu_r, start[2], A0, d_trim, f_global, large)
    fx, fy = f_global[0], f_global[1]
    if large:
        psi_mid = start[2] + nu_r[2] * (tau + 0.5 * h)
        c, s = math.cos(psi_mid), math.sin(psi_mid)
        f0, f1 = c * fx + s * fy, -s * fx + c * fy
        forcing = d_trim.copy()
        forcing[0] += f0
        forcing[1] += f1
        e_mid = matvec(I_half, mean) + matvec(G_half, forcing + remainder(nu_r, mean, f0, f1))
        return matvec(I_full, mean) + matvec(G_full, forcing + remainder(nu_r, e_mid, f0, f1))
    psi = start[2] + nu_r[2] * tau
    c, s = math.cos(psi), math.sin(psi)
    z = np.zeros(13)
    z[:6] = mean
    z[6] = 1.0
    z[7] = c * fx + s * fy
    z[8] = -s * fx + c * fy
    return matvec(M, z)[:6]


@njit(cache=True)
def gated_leg(
    mean_in: np.ndarray, cov_in: np.ndarray, prev_nu: np.ndarray, nu_r: np.ndarray,
    start: np.ndarray, duration: float, start_time: float, dt_obs: float, full: float,
    termination: int, f_global: np.ndarray, A0: np.ndarray, d_trim: np.ndarray,
    W: np.ndarray, M: np.ndarray, Phi: np.ndarray, Qd: np.ndarray, I_half: np.ndarray,
    G_half: np.ndarray, I_full: np.ndarray, G_full: np.ndarray, hx: float, hy: float,
    edges: np.ndarray, starts: np.ndarray, stop_below: float, out_mean: np.ndarray,
    out_cov: np.ndarray, memory_in: np.ndarray, refined: bool,
) -> tuple[int, float, np.ndarray, np.ndarray, np.ndarray]:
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

    ``refined`` (issue 16) linearises each constraint at its design point
    (``hull_gates``) and conditions each gate output's hit probability on the previous
    gate (``conditioned_hit``): ``memory_in`` (``pack_memory``; ``NO_MEMORY`` at a plan's
    start) is the previous gate's memory, carried through the same steps and the
    termination as the error, uncut. Without,
    the thesis's gates: linearised at the mean, each output's probability its marginal
    under the cut distribution (3.144), which counts a tail the previous gate has cut
    again.

    Writes the samples' mean and covariance (before any gate) into out_mean and out_cov
    and returns (status, log P(no hit), mean, cov, memory) at the leg's end.
    """
    taus, window = leg_samples(start_time, duration, dt_obs, full)
    mean = mean_in.copy()
    for i in range(3):
        mean[i] -= nu_r[i] - prev_nu[i]
    cov = cov_in.copy()
    size = memory_in.shape[0]
    mem_cov = memory_in[:, :size].copy()
    mem_mean = memory_in[:, size].copy()
    mem_limit = memory_in[6:, size + 1].copy()
    for i in range(3):
        mem_mean[i] -= nu_r[i] - prev_nu[i]
    S = taus.shape[0]
    k = starts.shape[0] - 1
    log_clear = 0.0
    gated = -1
    last_risk = -1.0
    h_rows = np.empty((5 * max(k, 1), 6))
    limits = np.empty(5 * max(k, 1))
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
                n = hull_gates(pose, mean, cov, hx, hy, edges, starts, h_rows, limits,
                               refined)
                lc, mem_mean, mem_cov, mem_limit = gate(mean, cov, mem_mean, mem_cov,
                                                        mem_limit, h_rows, limits, n, refined)
                log_clear += lc
                if log_clear < stop_below:
                    return STOPPED, log_clear, mean, cov, pack_memory(mem_mean, mem_cov,
                                                                      mem_limit)
        h = (taus[j + 1] if j + 1 < S else duration) - tau
        mean = _advance_mean(mean, tau, h, full, nu_r, start, A0, d_trim, f_global, M, I_half,
                             G_half, I_full, G_full)
        partial = abs(h - full) > 1e-12
        cov = flow_cov(cov, A0, W, h, True) if partial else sandwich(Phi, cov) + Qd
        if mem_mean.shape[0] > 6:
            mem_mean[:6] = _advance_mean(mem_mean[:6].copy(), tau, h, full, nu_r, start, A0,
                                         d_trim, f_global, M, I_half, G_half, I_full, G_full)
            n_mem = mem_mean.shape[0]
            mem_cov = (flow_cov(mem_cov, embed(A0, n_mem, 0.0), embed(W, n_mem, 0.0), h,
                                True) if partial else step_memory(mem_cov, Phi, Qd))
    if termination >= 0:
        mean, cov = switch(mean, cov, nu_r, start, duration, termination == ALONG, A0, d_trim,
                           W, f_global)
        if mem_mean.shape[0] > 6:
            e_mem, mem_cov = switch(mem_mean[:6].copy(), mem_cov, nu_r, start, duration,
                                    termination == ALONG, A0, d_trim, W, f_global)
            mem_mean[:6] = e_mem
    memory = pack_memory(mem_mean, mem_cov, mem_limit)
    if not (math.isfinite(log_clear) and np.all(np.isfinite(mean))
            and np.all(np.isfinite(cov)) and np.all(np.isfinite(memory))):
        return NONFINITE, log_clear, mean, cov, memory
    return OK, log_clear, mean, cov, memory
