"""Collision probability: particle absorption (Algorithm 6) and obstacle gates (Algorithm 7).

Algorithm 6 (3.7.3) is for a linear system x' = A x + G w, w ~ N(0, W), with a scalar
output y = c x of zero mean that must stay below a moving constraint d(t) > 0; it is valid
when the noise does not drive the output directly (c G W G^T c^T = 0).

Algorithm 7 (3.7.8) samples the obstacles once every dt_obs seconds along a plan (here at
the peak of the hit probability within each dt_obs window, see ``ObstacleGates``): at each
sample
the error distribution is cut by a gate toward the obstacles' nearest points (from the hull's
nearest point and its corners, ``hull_constraints``), and the cut distribution is replaced
by the normal of equal mean and covariance. The thesis prints
(3.137)-(3.138) as unnormalised moments and rescales only the off-diagonal terms of the cut
row by sqrt(Vd/V); here the whole state's mean and covariance are those of the truncated
joint normal (every other state regresses linearly on y), which is what "a normal of equal
mean and variance" means for the joint distribution and what numerical integration of the
truncated density confirms (tests/algorithms/test_collision.py).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely
from scipy.linalg import solve_continuous_lyapunov
from scipy.special import erf, log_ndtr, ndtr

from algorithms.control import Controller, design_controller
from algorithms.error_stats import (
    ALONG,
    CROSS,
    HEADING,
    LegPrediction,
    ManeuverDynamics,
    covariance_propagator,
    maneuver_dynamics,
    plan_controllers,
    predict_leg,
)
from algorithms.maneuvers import Maneuver, Plan
from algorithms.model import VesselModel
from algorithms.obstacles import Footprint, ObstacleMap

SQRT_2PI = np.sqrt(2.0 * np.pi)
MIN_GATE_VARIANCE = 1e-12
"""Gate variance (m^2) below which the error is treated as deterministic."""


class CollisionError(ValueError):
    """A system or constraint outside the validity of the absorption solution."""


class ClearanceBelow(Exception):  # noqa: N818 (a stop signal, not an error)
    """Raised by ``ObstacleGates`` when a leg's log P(no hit) falls below its floor."""


def absorption_rate(
    Sigma_y: np.ndarray, Sigma_c: np.ndarray, d: np.ndarray, d_dot: np.ndarray
) -> np.ndarray:
    """C(t) of (3.82) with n0 of (3.83); d = inf (no constraint) gives C = 0.

    C is the density of the surviving (truncated-normal) output at the wall times the
    flux across the moving wall, E[(y' - d')+] for y' ~ N(0, Sigma_c):
    sqrt(Sigma_c) phi(d'/sqrt(Sigma_c)) - d' (1 - Phi(d'/sqrt(Sigma_c))). At d' = 0 this is
    the thesis's bracket sqrt(Sigma_c / 2 pi); as printed, (3.82) keeps that term for any
    d' and so never lets a receding wall stop absorbing, which a Monte Carlo of System 2
    past a sinusoidal wall shows (13 points off after 35 s, against 4 with the exact flux).
    """
    Sigma_y, Sigma_c = np.asarray(Sigma_y, float), np.maximum(np.asarray(Sigma_c, float), 0.0)
    d, d_dot = np.broadcast_arrays(np.asarray(d, float), np.asarray(d_dot, float))
    finite = np.isfinite(d)
    dd = np.where(finite, d, 0.0)
    n0 = 0.5 * (1.0 + erf(dd / np.sqrt(2.0 * Sigma_y)))
    density = np.exp(-dd**2 / (2.0 * Sigma_y)) / (n0 * SQRT_2PI * np.sqrt(Sigma_y))
    root = np.sqrt(Sigma_c)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(root > 0, d_dot / root, np.sign(d_dot) * np.inf)
        flux = np.where(root > 0, root * np.exp(-0.5 * z**2) / SQRT_2PI, 0.0)
    flux = flux - d_dot * ndtr(-z)
    return np.where(finite, density * flux, 0.0)


def output_moments(
    A: np.ndarray, c: np.ndarray, Sigma: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Sigma_y = c Sigma c^T (3.80) and Sigma_c of (3.84), for Sigma of shape (..., n, n)."""
    Sy = np.einsum("i,...ij,j->...", c, Sigma, c)
    cA = c @ A
    cross = np.einsum("i,...ij,j->...", c, Sigma, cA)
    with np.errstate(divide="ignore", invalid="ignore"):
        Sc = np.einsum("i,...ij,j->...", cA, Sigma, cA) - np.where(Sy > 0, cross**2 / Sy, 0.0)
    return Sy, Sc


def survival_probability(
    A: np.ndarray,
    GWG: np.ndarray,
    c: np.ndarray,
    t: np.ndarray,
    d: np.ndarray,
    d_dot: np.ndarray,
    Sigma0: np.ndarray | None = None,
) -> np.ndarray:
    """Algorithm 6: Pa(t) on the time grid t for the constraint d(t) with rate d_dot(t).

    Sigma(t) comes from the exact propagator of (3.79) between grid points; where d becomes
    finite the particles already beyond it are absorbed at once (the gate of 3.7.5,
    Pa = n0); afterwards Pa' = -C Pa (3.81) is integrated by the trapezoidal rule on log Pa.
    """
    A, GWG, c = (np.asarray(x, dtype=float) for x in (A, GWG, c))
    t, d, d_dot = (np.asarray(x, dtype=float) for x in (t, d, d_dot))
    if abs(c @ GWG @ c) > 1e-12 * max(np.abs(GWG).max(), 1e-300):
        raise CollisionError("the noise drives the output directly (c G W G^T c^T != 0): "
                             "Algorithm 6 needs a second- or higher-order output")
    if np.any(d <= 0):
        raise CollisionError("the constraint d(t) must be positive")
    n = A.shape[0]
    Sigma = np.empty((len(t), n, n))
    Sigma[0] = np.zeros((n, n)) if Sigma0 is None else Sigma0
    for k in range(1, len(t)):
        Phi, Qd = covariance_propagator(A, GWG, t[k] - t[k - 1])
        Sigma[k] = Phi @ Sigma[k - 1] @ Phi.T + Qd
    Sy, Sc = output_moments(A, c, Sigma)
    active = np.isfinite(d) & (Sy > 0)
    rate = np.zeros(len(t))
    rate[active] = absorption_rate(Sy[active], Sc[active], d[active], d_dot[active])
    log_pa = np.zeros(len(t))
    onset = np.flatnonzero(active[1:] & ~active[:-1]) + 1
    if active[0]:
        onset = np.concatenate([[0], onset])
    jumps = np.zeros(len(t))
    jumps[onset] = log_ndtr(d[onset] / np.sqrt(Sy[onset]))
    steps = 0.5 * (rate[1:] + rate[:-1]) * np.diff(t) * (active[1:] & active[:-1])
    log_pa[1:] = -np.cumsum(steps)
    return np.exp(log_pa + np.cumsum(jumps))


def truncated_moments(
    mean: np.ndarray, V: np.ndarray, d: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """P(y < d), E[y | y < d] and Var[y | y < d] for y ~ N(mean, V) (3.136)-(3.138).

    Normalised by the surviving mass (the thesis prints the unnormalised integrals).
    """
    sd = np.sqrt(V)
    alpha = (d - mean) / sd
    p_clear = ndtr(alpha)
    # Mills ratio phi/Phi, stable far into the lower tail.
    lam = np.exp(-0.5 * alpha**2 - 0.5 * np.log(2.0 * np.pi) - log_ndtr(alpha))
    return p_clear, mean - sd * lam, V * np.maximum(1.0 - alpha * lam - lam**2, 0.0)


def gate_update(
    mean: np.ndarray, cov: np.ndarray, h: np.ndarray, limit: float
) -> tuple[float, np.ndarray, np.ndarray]:
    """One gate of Algorithm 7 (steps 8-12) on one error distribution.

    mean (6,) and cov (6, 6) are the reference-local error e0; the run hits when the
    output y = h . e0 >= ``limit``. With h the unit vector toward the obstacle in the
    reference frame's [along, cross] entries this is the rotation J_d of (3.143); a heading
    entry adds the hull point's swing with the heading error. Returns the probability of
    clearing the gate and the mean and covariance of the normal that matches the surviving
    distribution's moments (3.139).
    """
    ybar = float(h @ mean)
    Sh = cov @ h
    V = float(h @ Sh)
    if V <= MIN_GATE_VARIANCE:
        # A (nearly) deterministic error passes or hits with certainty and is not reshaped.
        return float(ybar < limit), mean, cov
    p_clear, y_d, V_d = truncated_moments(ybar, V, limit)
    gain = Sh / V
    new_cov = cov + (V_d - V) * np.outer(gain, gain)
    return float(p_clear), mean + gain * (y_d - ybar), 0.5 * (new_cov + new_cov.T)


def optimal_sample_time(A0: np.ndarray, W: np.ndarray, index: int = CROSS) -> float:
    """dt_obs of (3.142) for the steady error of a forward trim (Algorithm 7, steps 1-2).

    The wall sits at d0 = 2 sd of the steady output; C is its absorption rate (3.82), and
    dt_obs is the time in which exp(-C dt) equals the probability (3.141) of clearing a
    second gate at d0 right after the first.
    """
    Sigma = solve_continuous_lyapunov(A0, -W)
    c = np.zeros(A0.shape[0])
    c[index] = 1.0
    Sy, Sc = output_moments(A0, c, Sigma)
    d0 = 2.0 * np.sqrt(Sy)
    C = float(absorption_rate(Sy, Sc, d0, 0.0))
    _, y_d, V_d = truncated_moments(0.0, Sy, d0)
    p_gates = float(ndtr((d0 - y_d) / np.sqrt(V_d)))
    return -np.log(p_gates) / C


def forward_sample_time(model: VesselModel, U: float) -> float:
    """dt_obs of (3.142) for the forward trim b at speed U under the vessel's LQR."""
    dyn = maneuver_dynamics(model, design_controller(model, np.array([U, 0.0, 0.0]), True),
                            model.W_nu)
    return optimal_sample_time(dyn.A0, dyn.W)


def gate_windows(start: float, duration: float, dt_obs: float) -> np.ndarray:
    """Leg-local edges [0, ..., duration] of the windows that the plan-time grid j dt_obs
    cuts a leg starting at plan time ``start`` into; each window gets one gate."""
    first = math.ceil(start / dt_obs - 1e-9)
    grid = np.arange(first, math.ceil((start + duration) / dt_obs - 1e-9)) * dt_obs - start
    grid = grid[(grid > 1e-9) & (grid < duration - 1e-9)]
    return np.concatenate([[0.0], grid, [duration]])


def window_samples(edges: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample times every ``step`` from each window's start (the prediction's sample points
    within the windows ``edges``) and each sample's window index."""
    taus = [np.arange(lo, hi - 1e-9, step) for lo, hi in itertools.pairwise(edges)]
    return np.concatenate(taus), np.concatenate([np.full(len(t), i) for i, t in enumerate(taus)])


@dataclass
class ObstacleGates:
    """The gates of Algorithm 7 on one maneuver, as a ``predict_leg`` hook (steps 5-13).

    Each window of ``gate_windows`` gets one gate. The spacing (3.142) is derived for a wall
    alongside the path, where any time in a window is as good as another; passing an
    obstacle's corner, or right after a transition has widened the distribution, the risk
    peaks for a second or two, and a grid of fixed phase samples it wherever it happens to
    fall: predicted/measured 0.55 on the plan ec5b5b5b5a5b5aw(7,0) of islands_current,
    whose stern swings past the lower island's corner between two grid times, 0.64 on
    wall_backout's first robust plan, whose heading spread jumps at a turn's end. So at
    every sample the hook estimates the probability of a hit there (``_risk``) and gates
    at the first sample where it falls (just past the window's peak), or at the window's
    last sample: 1.24 and 1.32 on those two plans, 0.92-1.08 on every scenario's chosen
    plans (benchmarks/collision_vs_montecarlo.py). The linearised geometry is least
    accurate at such a peak (a hull corner sweeping past an obstacle's vertex), so the
    result depends on where the samples fall: with 0.25 s samples and steps the islands
    plan gives 1.57.

    At a gate the hull is placed at the predicted mean pose. Each obstacle within reach is
    gated once for every hull point that may come nearest to it (``hull_constraints``);
    ``gate_update`` cuts the distribution at each in turn, as Algorithm 7 does obstacle by
    obstacle. ``log_clear`` accumulates log prod (1 - P_hit,j,k) of (3.144); once it falls
    below ``stop_below`` the hook raises ``ClearanceBelow`` (the caller has no use for the
    rest of the leg).
    """

    maneuver: Maneuver
    obstacles: ObstacleMap
    footprint: Footprint
    taus: np.ndarray
    window: np.ndarray
    log_clear: float = 0.0
    stop_below: float = -math.inf
    _gated: int = -1
    _last_risk: float = -1.0
    _next: int = 0
    _nominal: tuple[np.ndarray, np.ndarray] | None = None

    def __call__(self, tau: float, mean: np.ndarray, cov: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        j = self._next
        if not (j < len(self.taus) and self.taus[j] == tau):
            j = int(np.argmin(np.abs(self.taus - tau)))
        self._next = j + 1
        w = self.window[j]
        if not self.obstacles.polygons or self._gated == w:
            return mean, cov
        if j == 0 or self.window[j - 1] != w:
            self._last_risk = -1.0
        last = j + 1 == len(self.taus) or self.window[j + 1] != w
        if not last:
            risk = self._risk(j, mean, cov)
            if not risk < self._last_risk:
                self._last_risk = risk
                return mean, cov
        self._gated = w
        ref = self.poses[j] if self.taus[j] == tau else self.maneuver.reference(tau)
        h, limit = hull_constraints(ref, mean, cov, self.obstacles, self.footprint)
        for k in range(len(limit)):
            p, mean, cov = gate_update(mean, cov, h[k], float(limit[k]))
            self.log_clear += math.log(max(p, 1e-300))
        if self.log_clear < self.stop_below:
            raise ClearanceBelow
        return mean, cov

    @cached_property
    def poses(self) -> np.ndarray:
        """The maneuver's reference poses (S, 3) at the samples."""
        return self.maneuver.reference(self.taus)

    def _risk(self, j: int, mean: np.ndarray, cov: np.ndarray) -> float:
        """The largest single-constraint hit probability at sample j, from the constraints
        at the nominal pose (``nominal_constraints``, once per leg): to find the peak."""
        if self._nominal is None:
            self._nominal = nominal_constraints(self.maneuver, self.taus, self.obstacles,
                                                self.footprint, self.poses)
        h, d = self._nominal[0][j], self._nominal[1][j]
        V = ((h @ cov) * h).sum(axis=1)
        z = (d - h @ mean) / np.sqrt(np.maximum(V, MIN_GATE_VARIANCE))
        return float(ndtr(-z.min()))


def nominal_constraints(
    m: Maneuver, taus: np.ndarray, obstacles: ObstacleMap, footprint: Footprint,
    poses: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Gate outputs h (S, R, 6) and distances d (S, R) of the hull's nearest point and its
    corners to every obstacle (R = 5 k) at the nominal poses of m at ``taus``: the
    constraints of ``hull_constraints`` linearised at the reference, h . e0 >= d, for
    all samples in one vectorised geometry query. ``poses`` are m's reference poses at
    taus when the caller has them."""
    poses = m.reference(taus) if poses is None else poses
    S, k = len(poses), len(obstacles.polygons)
    corners = footprint.corners(poses)
    dist, direction, point = obstacles.nearest_points(np.concatenate(
        [shapely.polygons(corners), shapely.points(corners.reshape(-1, 2))]))
    d = np.concatenate([dist[:S], dist[S:].reshape(S, 4 * k)], axis=1)
    u = np.concatenate([direction[:S], direction[S:].reshape(S, 4 * k, 2)], axis=1)
    arm = np.concatenate([point[:S], point[S:].reshape(S, 4 * k, 2)], axis=1) - poses[:, None, :2]
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    h = np.zeros((S, 5 * k, 6))
    h[..., ALONG] = c * u[..., 0] + s * u[..., 1]
    h[..., CROSS] = -s * u[..., 0] + c * u[..., 1]
    h[..., HEADING] = u[..., 1] * arm[..., 0] - u[..., 0] * arm[..., 1]
    return h, d


def hull_constraints(
    ref: np.ndarray, mean: np.ndarray, cov: np.ndarray, obstacles: ObstacleMap,
    footprint: Footprint,
) -> tuple[np.ndarray, np.ndarray]:
    """The gate outputs h (n, 6) and limits (n,) at one gate: the hull hits when h . e0 >=
    limit for any row (3.143, step 8).

    With the hull at the mean pose, a hull point p at distance d from an obstacle, along
    the unit vector u toward the obstacle's nearest point, moves toward it by
    u . (R(psi_r) [x_e0, y_e0]) + psi_e0 (u x (p - centre)) to first order: the rotation
    J_d of (3.143) plus the point's swing with the heading error. The nearest point of the
    hull at the mean pose is not the only one that can touch: a heading error of the other
    sign swings the other end of the hull toward the same wall. So each obstacle within
    reach is gated for its nearest hull point and for every hull corner, leaving out a
    constraint whose output is almost the same as (correlation above
    IMPLIED_CORRELATION) a nearer one's, which it would only count twice.
    """
    c, s = math.cos(ref[2]), math.sin(ref[2])
    ex, ey = float(mean[ALONG]), float(mean[CROSS])
    pose = np.array([ref[0] + (c * ex - s * ey), ref[1] + (s * ex + c * ey),
                     ref[2] + mean[HEADING]])
    # The hull's points move with the position error and swing with the heading error by
    # at most the half diagonal: beyond REACH_SD such sd an obstacle is not gated.
    half_diagonal = 0.5 * math.hypot(footprint.length, footprint.width)
    # largest eigenvalue of the (symmetric, lower triangle) position covariance
    sxx, sxy, syy = cov[ALONG, ALONG], cov[CROSS, ALONG], cov[CROSS, CROSS]
    lam = 0.5 * (sxx + syy) + math.hypot(0.5 * (sxx - syy), sxy)
    reach = REACH_SD * (math.sqrt(max(lam, 0.0)) + half_diagonal * math.sqrt(
        max(cov[HEADING, HEADING], 0.0)))
    # No hull point is nearer an obstacle than the centre less the half diagonal.
    if not np.any(obstacles.distance(pose[:2]) <= reach + half_diagonal):
        return _NO_CONSTRAINTS
    corners = footprint.corners(pose)
    dist, direction, point = obstacles.nearest_points(np.concatenate(
        [shapely.polygons(corners), shapely.points(corners[0])]))
    near = np.flatnonzero(dist[0] <= reach)
    if near.size == 0:
        return _NO_CONSTRAINTS
    # rows: the hull's nearest point to each near obstacle, then each corner's
    d = np.concatenate([dist[0, near], dist[1:, near].T.ravel()])
    u = np.concatenate([direction[0, near], np.transpose(direction[1:, near], (1, 0, 2)
                                                         ).reshape(-1, 2)])
    arm = np.concatenate([point[0, near], np.transpose(point[1:, near], (1, 0, 2)
                                                       ).reshape(-1, 2)]) - pose[:2]
    h = np.zeros((len(d), 6))
    h[:, ALONG] = c * u[:, 0] + s * u[:, 1]
    h[:, CROSS] = -s * u[:, 0] + c * u[:, 1]
    h[:, HEADING] = u[:, 1] * arm[:, 0] - u[:, 0] * arm[:, 1]
    hS = h @ cov
    V = (hS * h).sum(axis=1)
    far = d > REACH_SD * np.sqrt(np.maximum(V, 0.0))
    cross, var = (hS @ h.T).tolist(), V.tolist()
    order = np.argsort(d, kind="stable")
    keep: list[int] = []
    for i in order[~far[order]].tolist():
        if not (keep and _implied(cross[i], var, i, keep)):
            keep.append(i)
    return h[keep], h[keep] @ mean + d[keep]


_NO_CONSTRAINTS = (np.zeros((0, 6)), np.zeros(0))


def _implied(cross: list[float], var: list[float], i: int, keep: list[int]) -> bool:
    """Whether output i's correlation with any kept output exceeds IMPLIED_CORRELATION
    (``cross`` is row i of the outputs' covariance, ``var`` their variances)."""
    products = [var[i] * var[k] for k in keep]
    if min(products) < 0.0:
        raise ValueError("a gate output has negative variance")
    return any(cross[k] > IMPLIED_CORRELATION * math.sqrt(p)
               for k, p in zip(keep, products, strict=True))


IMPLIED_CORRELATION = 0.99
"""Correlation of two gate outputs above which the farther constraint is left out."""


REACH_SD = 8.0
"""Constraints farther than this many sd of their output from the mean are not gated: they
would clear with probability 1 - 6e-16."""


def leg_with_gates(
    m: Maneuver,
    dyn: ManeuverDynamics,
    prev_nu: np.ndarray,
    mean: np.ndarray,
    cov: np.ndarray,
    *,
    start_time: float,
    dt_obs: float,
    obstacles: ObstacleMap,
    footprint: Footprint,
    f_global: np.ndarray,
    max_step: float = 0.5,
    linearize: str = "mean",
    stop_below: float = -math.inf,
) -> tuple[LegPrediction, float] | None:
    """One maneuver of Algorithm 7: the leg's prediction, sampled every ``max_step`` within
    each gate window, and log P(no hit on this leg). ``linearize`` is ``predict_leg``'s.
    None as soon as log P(no hit) falls below ``stop_below`` (the planner's bound beyond
    which the child is dominated anyway)."""
    taus, window = window_samples(gate_windows(start_time, m.duration, dt_obs), max_step)
    gates = ObstacleGates(m, obstacles, footprint, taus, window, stop_below=stop_below)
    try:
        leg = predict_leg(m, dyn, prev_nu, mean, cov, taus, f_global=f_global,
                          max_step=max_step, gate=gates, linearize=linearize)
    except ClearanceBelow:
        return None
    return leg, gates.log_clear


def plan_collision_probability(
    plan: Plan,
    model: VesselModel,
    obstacles: ObstacleMap,
    footprint: Footprint,
    *,
    dt_obs: float | None = None,
    controllers: tuple[Controller, ...] | None = None,
    linearize: str = "mean",
) -> float:
    """Phit of (3.144) for a whole plan (Algorithm 7), leg by leg as the planner does it.

    dt_obs defaults to (3.142) for the vessel's forward trim b at the plan's speed;
    ``linearize`` is ``predict_leg``'s (the planner uses ``PLANNER_LINEARIZE``).
    """
    controllers = plan_controllers(model, plan) if controllers is None else controllers
    f_global = np.array([model.param("fU"), model.param("fV")])
    dyns: dict[int, ManeuverDynamics] = {}
    for ctrl in controllers:
        dyns.setdefault(id(ctrl), maneuver_dynamics(model, ctrl, model.W_nu))
    if dt_obs is None:
        dt_obs = forward_sample_time(model, max(abs(m.nu_r[0]) for m in plan.maneuvers))
    mean, cov, prev_nu, log_clear = np.zeros(6), np.zeros((6, 6)), plan.start_nu, 0.0
    for m, start, ctrl in zip(plan.maneuvers, plan.starts, controllers, strict=True):
        leg, lc = leg_with_gates(m, dyns[id(ctrl)], prev_nu, mean, cov, start_time=start,
                                 dt_obs=dt_obs, obstacles=obstacles, footprint=footprint,
                                 f_global=f_global, linearize=linearize)
        mean, cov, prev_nu, log_clear = leg.end_mean, leg.end_cov, m.nu_r, log_clear + lc
    return float(-np.expm1(log_clear))
