"""Collision probability: particle absorption (Algorithm 6) and obstacle gates (Algorithm 7).

Algorithm 6 (3.7.3) is for a linear system x' = A x + G w, w ~ N(0, W), with a scalar
output y = c x of zero mean that must stay below a moving constraint d(t) > 0; it is valid
when the noise does not drive the output directly (c G W G^T c^T = 0).

Algorithm 7 (3.7.8) samples the obstacles once every dt_obs seconds along a plan (here at
the peak of the hit probability within each dt_obs window, see ``leg_with_gates``): at each
sample the error distribution is cut by a gate toward the obstacles' nearest points (from
the hull's nearest point and its corners), and the cut distribution is replaced by the
normal of equal mean and covariance (``gate_kernel.gate_update``). The thesis prints
(3.137)-(3.138) as unnormalised moments and rescales only the off-diagonal terms of the cut
row by sqrt(Vd/V); here the whole state's mean and covariance are those of the truncated
joint normal (every other state regresses linearly on y), which is what "a normal of equal
mean and variance" means for the joint distribution and what numerical integration of the
truncated density confirms (tests/algorithms/test_collision.py). The probability of each
gate is not the thesis's marginal under that cut distribution, whose tail beyond the last
limit the next gate would count again (1.3-3.9x over past a wall), but conditioned on the
previous gate under the prediction without cuts, with each hull corner's constraint
linearised at its design point (issue 16, ``gate_kernel.conditioned_hit`` and
``design_point_row``; ``refined=False`` gives the thesis's). The planner evaluates
Algorithm 7 on every candidate leg, so its sample loop runs compiled
(``algorithms.gate_kernel``).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import solve_continuous_lyapunov
from scipy.special import erf, log_ndtr, ndtr

from algorithms.control import Controller, design_controller
from algorithms.error_stats import (
    CROSS,
    LegPrediction,
    ManeuverDynamics,
    covariance_propagator,
    maneuver_dynamics,
    plan_controllers,
    termination_index,
)
from algorithms.gate_kernel import NO_MEMORY, NONFINITE, STOPPED, gated_leg
from algorithms.maneuvers import Maneuver, Plan
from algorithms.model import VesselModel
from algorithms.obstacles import Footprint, ObstacleMap

SQRT_2PI = np.sqrt(2.0 * np.pi)


class CollisionError(ValueError):
    """A system or constraint outside the validity of the absorption solution."""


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
    stop_below: float = -math.inf,
    memory: np.ndarray = NO_MEMORY,
    refined: bool = True,
) -> tuple[LegPrediction, float, np.ndarray] | None:
    """One maneuver of Algorithm 7 (steps 5-13): the leg's prediction, log P(no hit on
    this leg) and the gate memory at its end, or None as soon as log P(no hit) falls below
    ``stop_below`` (the planner's bound beyond which the child is dominated anyway). Raises
    ValueError where the prediction is not finite.

    ``memory`` is the previous leg's (``NO_MEMORY`` at the plan's start): the last gate
    so far, on which the next gate's hit probability is conditioned
    (``gate_kernel.conditioned_hit``), each constraint linearised at its design point
    (``gate_kernel.design_point_row``). ``refined=False`` gives the thesis's gates,
    linearised at the mean and unconditioned (3.144), which count the tail each cut
    leaves again at the next gate: 1.3-1.8x over past a wall (benchmarks/wall_gates.py).

    The error is predicted as ``predict_leg`` does with ``linearize="mean-path"`` (the mean
    relinearised where it is large, the covariance through the trim's cached propagators),
    sampled every ``max_step`` from the leg's start, by the compiled loop of
    ``gate_kernel.gated_leg``, then the termination criterion. Each gate window of
    ``gate_kernel.leg_samples`` gets one gate. The spacing (3.142) is derived for a wall
    alongside the path, where any time in a window is as good as another; passing an
    obstacle's corner, or right after a transition has widened the distribution, the risk
    peaks for a second or two, and a grid of fixed phase samples it wherever it happens to
    fall:
    predicted/measured 0.55 on the plan ec5b5b5b5a5b5aw(7,0) of islands_narrow_gap, whose
    stern swings past the lower island's corner between two grid times, 0.64 on
    wall_backout's first robust plan, whose heading spread jumps at a turn's end. So at
    every sample the kernel estimates the probability of a hit there and gates at the
    first sample where it falls (just past the window's peak), or at the window's last
    sample (benchmarks/collision_vs_montecarlo.py prints the result against the Monte
    Carlo). At a gate the hull is placed at the predicted mean pose; each obstacle within
    reach is gated once for every hull point that may come nearest to it (its nearest
    point and each corner: a heading error of either sign swings one end of the hull
    toward a wall alongside), leaving out a constraint whose output is almost the same as
    a nearer one's, and the distribution is cut at each in turn, as Algorithm 7 does
    obstacle by obstacle; log P(no hit) accumulates log prod (1 - P_hit,j,k) of (3.144).
    """
    index = termination_index(m.letter, m.nu_r)
    taus = np.arange(0.0, m.duration - 1e-9, max_step)
    out_mean = np.empty((len(taus), 6))
    out_cov = np.empty((len(taus), 6, 6))
    edges = obstacles.edges
    status, log_clear, mean, cov, memory = gated_leg(
        mean, np.ascontiguousarray(cov), prev_nu, m.nu_r, m.start, m.duration, start_time,
        dt_obs, max_step, -1 if index is None else index, f_global, dyn.A0, dyn.d, dyn.W,
        *_step_propagators(dyn, max_step), 0.5 * footprint.length, 0.5 * footprint.width,
        edges.edges, edges.starts, stop_below, out_mean, out_cov, memory, refined)
    if status == STOPPED:
        return None
    if status == NONFINITE:
        raise ValueError(f"the predicted error on maneuver '{m.letter}' is not finite: the "
                         "plan leaves the model's domain")
    return LegPrediction(taus, out_mean, out_cov, mean, cov), log_clear, memory


def _step_propagators(dyn: ManeuverDynamics, h: float) -> tuple[np.ndarray, ...]:
    """A trim's propagators over a whole step h for ``gated_leg``: the linear mean (3.74),
    Phi and Qd (3.62), and the half- and whole-step integrators."""
    key = ("kernel", h)
    if key not in dyn.cache:
        dyn.cache[key] = tuple(np.ascontiguousarray(x) for x in (
            *dyn.cached_step(h), *dyn.cached_integrator(0.5 * h), *dyn.cached_integrator(h)))
    return dyn.cache[key]


def plan_collision_probability(
    plan: Plan,
    model: VesselModel,
    obstacles: ObstacleMap,
    footprint: Footprint,
    *,
    dt_obs: float | None = None,
    controllers: tuple[Controller, ...] | None = None,
    refined: bool = True,
) -> float:
    """Phit of (3.144) for a whole plan (Algorithm 7), leg by leg as the planner does it,
    each gate conditioned on the previous one (``refined``, see ``leg_with_gates``).

    dt_obs defaults to (3.142) for the vessel's forward trim b at the plan's speed.
    """
    controllers = plan_controllers(model, plan) if controllers is None else controllers
    f_global = np.array([model.param("fU"), model.param("fV")])
    dyns: dict[int, ManeuverDynamics] = {}
    for ctrl in controllers:
        dyns.setdefault(id(ctrl), maneuver_dynamics(model, ctrl, model.W_nu))
    if dt_obs is None:
        dt_obs = forward_sample_time(model, max(abs(m.nu_r[0]) for m in plan.maneuvers))
    mean, cov, prev_nu, log_clear = np.zeros(6), np.zeros((6, 6)), plan.start_nu, 0.0
    memory = NO_MEMORY
    for m, start, ctrl in zip(plan.maneuvers, plan.starts, controllers, strict=True):
        leg, lc, memory = leg_with_gates(
            m, dyns[id(ctrl)], prev_nu, mean, cov, start_time=start, dt_obs=dt_obs,
            obstacles=obstacles, footprint=footprint, f_global=f_global, memory=memory,
            refined=refined)
        mean, cov, prev_nu, log_clear = leg.end_mean, leg.end_cov, m.nu_r, log_clear + lc
    return float(-np.expm1(log_clear))
