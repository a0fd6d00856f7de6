"""Model uncertainty in a plan's collision risk by Gauss-Hermite quadrature (thesis 5.3-5.4).

The free parameters beta_f ~ N(beta_hat, P) are integrated out of Phit by the tensor-product
Gauss-Hermite rule (5.27)-(5.30): probabilists' nodes and weights normalised to N(0, 1)
(``numpy.polynomial.hermite_e.hermegauss``, weights / sqrt(2 pi); the thesis's (5.27)
writes the physicists' kernel e^{-x^2}, but (5.30) computes these), n_H per dimension,
N_H = n_H^m points. Each point x_j maps to a parameter vector by (5.31),
beta_j = beta_hat + S x_j with S the symmetric square root of the *current* predicted
covariance, so a point stays the same point from one maneuver to the next as P shrinks
(5.38)-(5.40); the thesis's V_P sqrt(D_P) from a sorting eigen-solver would re-pair them.

At each point the closed loop is designed on the estimate and driven on the point's true
model (5.32)-(5.33): A0_j = [[a_j - b_j K_nu, -b_j K_eta0], [I, S_nu^T]] with the estimate's
LQR gain K, and the forcing d_j = (a_j - b_j b_inv(est) a_est) nu_r = a_j nu_r + b_j tau_ff;
its error statistics and Algorithm 7's gates are those of ``gate_kernel.gated_leg`` on that
loop, and Phit = 1 - sum_j w_j P(no hit)_j. A point whose true loop is unstable (or whose
prediction leaves the model's domain) counts as a collision: its weight is lost.

The parameter covariance the points are mapped by is the learner's predicted covariance
after the maneuvers so far (``algorithms.convergence``), predicted once, from the nominal
error statistics (Algorithm 5 without gates on the estimate; 5.4.2 "Error Statistics"):
at maneuver k the points are beta_hat + S(P_k) x_j, P_0 the prior. A ``RiskState`` carries
everything per maneuver (each point's error mean, covariance and log P(no hit), the nominal
statistics and the convergence state), so adding a leg costs one leg per point
(``advance``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from numpy.polynomial.hermite_e import hermegauss

from algorithms.collision import _step_propagators
from algorithms.control import Controller, s_nu
from algorithms.convergence import (
    ConvergenceState,
    LearningProblem,
    advance_leg,
    learning_problem,
    parameter_covariance,
    start,
)
from algorithms.error_stats import HEADING, ManeuverDynamics, termination_index
from algorithms.free_parameters import ModelUncertainty
from algorithms.gate_kernel import NO_MEMORY, OK, gated_leg
from algorithms.maneuvers import Maneuver, Plan
from algorithms.model import VesselModel
from algorithms.obstacles import Footprint, ObstacleMap
from algorithms.small_linalg import matmul


def hermite_rule(order: int, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """Tensor-product Gauss-Hermite nodes x (order^dim, dim) and weights w (order^dim,) for
    E[g(x)], x ~ N(0, I_dim) (5.29)-(5.30): exact for polynomials of degree 2 order - 1 in
    each coordinate. The first coordinate varies slowest ((5.38)'s column order)."""
    nodes, weights = hermegauss(order)
    weights = weights / math.sqrt(2.0 * math.pi)
    grid = np.meshgrid(*([nodes] * dim), indexing="ij")
    wgrid = np.meshgrid(*([weights] * dim), indexing="ij")
    x = np.stack([g.ravel() for g in grid], axis=1)
    w = np.prod(np.stack([g.ravel() for g in wgrid], axis=1), axis=1)
    return x, w


def covariance_root(P: np.ndarray) -> np.ndarray:
    """The symmetric square root S = S^T, S S = P (of a positive semi-definite P): continuous
    in P, so a quadrature point mapped by it moves continuously as P changes."""
    w, V = np.linalg.eigh(0.5 * (P + P.T))
    return (V * np.sqrt(np.maximum(w, 0.0))) @ V.T


def parameter_points(mean: np.ndarray, P: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(5.31): the parameter vectors beta_j = mean + S x_j (N, m) of the nodes x (N, m)."""
    return np.asarray(mean, dtype=float) + x @ covariance_root(P).T


# ------------------------------------------------------------- the points' true closed loops


@njit(cache=True)
def _expm(Z: np.ndarray) -> np.ndarray:
    """e^Z of a small matrix by scaling and squaring its Taylor series: scaled to a 1-norm
    of at most 1/2, 14 terms leave a truncation error below 1e-17 (the tests compare it with
    scipy's expm). Compiled, because the points' propagators are new at every search node
    and scipy's per-call overhead would be most of their cost."""
    n = Z.shape[0]
    norm = 0.0
    for j in range(n):
        col = 0.0
        for i in range(n):
            col += abs(Z[i, j])
        norm = max(norm, col)
    squarings = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    X = Z / 2.0**squarings
    E = np.eye(n)
    term = np.eye(n)
    for k in range(1, 15):
        term = matmul(term, X) / k
        E += term
    for _ in range(squarings):
        E = matmul(E, E)
    return E


@njit(cache=True)
def _propagators(A0: np.ndarray, d: np.ndarray, S1T: np.ndarray, W: np.ndarray, h: float
                 ) -> tuple[np.ndarray, ...]:
    """Each point's step propagators over h for ``gated_leg``, as ``ManeuverDynamics`` gives
    them (``collision._step_propagators``): the mean's 13x13 transition (3.74), Phi and Qd
    by Van Loan's exponential (3.63)-(3.65), and the integrators (e^{A0 s}, int e^{A0 s})
    of h/2 and h (the latter the square of the former)."""
    N = A0.shape[0]
    M, Phi, Qd = np.empty((N, 13, 13)), np.empty((N, 6, 6)), np.empty((N, 6, 6))
    I_half, G_half = np.empty((N, 6, 6)), np.empty((N, 6, 6))
    I_full, G_full = np.empty((N, 6, 6)), np.empty((N, 6, 6))
    for j in range(N):
        Z = np.zeros((13, 13))
        Z[:6, :6] = A0[j]
        Z[:6, 6] = d[j]
        for i in range(6):
            Z[i, 7 + i] = 1.0
        Z[7:, 7:] = S1T
        M[j] = _expm(Z * h)
        V = np.zeros((12, 12))
        V[:6, :6] = -A0[j]
        V[:6, 6:] = W
        V[6:, 6:] = A0[j].T
        E = _expm(V * h)
        P = E[6:, 6:].T.copy()
        Q = matmul(P, E[:6, 6:].copy())
        Phi[j] = P
        Qd[j] = 0.5 * (Q + Q.T)
        Y = np.zeros((12, 12))
        Y[:6, :6] = A0[j]
        for i in range(6):
            Y[i, 6 + i] = 1.0
        E = _expm(Y * (0.5 * h))
        ih, gh = E[:6, :6].copy(), E[:6, 6:].copy()
        I_half[j], G_half[j] = ih, gh
        I_full[j] = matmul(ih, ih)
        G_full[j] = matmul(ih, gh) + gh
    return M, Phi, Qd, I_half, G_half, I_full, G_full


@njit(cache=True)
def _point_legs(
    mean: np.ndarray, cov: np.ndarray, memory: np.ndarray, memory_size: np.ndarray,
    alive: np.ndarray, prev_nu: np.ndarray, nu_r: np.ndarray, start_pose: np.ndarray,
    duration: float, start_time: float, dt_obs: float, full: float, termination: int,
    f_global: np.ndarray, A0: np.ndarray, d: np.ndarray, W: np.ndarray, M: np.ndarray,
    Phi: np.ndarray, Qd: np.ndarray, I_half: np.ndarray, G_half: np.ndarray,
    I_full: np.ndarray, G_full: np.ndarray, hx: float, hy: float, edges: np.ndarray,
    starts: np.ndarray, out_mean: np.ndarray, out_cov: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``gate_kernel.gated_leg`` for every live point (status -1 for the others): status,
    log P(no hit) on this leg, end mean and covariance, the last gate's memory (padded to
    one size, each point's own size beside it), samples into out_mean/out_cov. A point's
    memory (n, n + 2) is ``memory[j, :n, :n + 2]``."""
    N = mean.shape[0]
    status = np.full(N, -1, dtype=np.int64)
    log_clear = np.zeros(N)
    end_mean, end_cov = mean.copy(), cov.copy()
    kept = []
    for j in range(N):
        n = memory_size[j]
        mem = np.ascontiguousarray(memory[j, :n, :n + 2])
        if alive[j]:
            st, lc, me, co, mem = gated_leg(
                mean[j], cov[j], prev_nu, nu_r, start_pose, duration, start_time, dt_obs,
                full, termination, f_global[j], A0[j], d[j], W, M[j], Phi[j], Qd[j],
                I_half[j], G_half[j], I_full[j], G_full[j], hx, hy, edges, starts, -math.inf,
                out_mean[j], out_cov[j], mem, True)
            status[j] = st
            log_clear[j] = lc
            end_mean[j] = me
            end_cov[j] = co
        kept.append(mem)
    size = np.empty(N, dtype=np.int64)
    for j in range(N):
        size[j] = kept[j].shape[0]
    L = size.max()
    out_memory = np.zeros((N, L, L + 2))
    for j in range(N):
        n = size[j]
        out_memory[j, :n, :n + 2] = kept[j]
    return status, log_clear, end_mean, end_cov, out_memory, size


@dataclass(frozen=True, eq=False)
class PointDynamics:
    """The points' true closed loops under one controller at one covariance P: parameter
    vectors (N, 10), A0 (N, 6, 6), d (N, 6), the global force (N, 2), the unstable mask
    and ``gated_leg``'s step propagators."""

    betas: np.ndarray
    A0: np.ndarray
    d: np.ndarray
    f_global: np.ndarray
    unstable: np.ndarray
    propagators: tuple[np.ndarray, ...]


def point_dynamics(vessel: VesselModel, betas: np.ndarray, ctrl: Controller, W: np.ndarray,
                   h: float) -> PointDynamics:
    """The closed loop of ``ctrl`` (designed on ``vessel``) driven on each true parameter
    vector of betas (N, 10) (5.32)-(5.33); unstable where a pole the controller regulates
    (all six with position feedback, else the velocity loop's) has real part >= 0."""
    a11, b1, a22, a23, b2, a32, a33, b3 = (betas[:, i] for i in range(8))
    N = len(betas)
    a = np.zeros((N, 3, 3))
    a[:, 0, 0], a[:, 1, 1], a[:, 1, 2], a[:, 2, 1], a[:, 2, 2] = a11, a22, a23, a32, a33
    b = np.zeros((N, 3, 2))
    b[:, 0, 0], b[:, 1, 1], b[:, 2, 1] = b1, b2, b3
    A0 = np.zeros((N, 6, 6))
    A0[:, :3, :3] = a - b @ ctrl.K[:, :3]
    A0[:, :3, 3:] = -b @ ctrl.K[:, 3:]
    A0[:, 3:, :3] = np.eye(3)
    A0[:, 3:, 3:] = s_nu(ctrl.nu_r).T
    d = np.zeros((N, 6))
    d[:, :3] = a @ ctrl.nu_r + b @ ctrl.tau_ff
    block = A0 if ctrl.position_feedback else A0[:, :3, :3]
    with np.errstate(all="ignore"):
        unstable = ~(np.linalg.eigvals(block).real.max(axis=1) < 0.0)
    r = ctrl.nu_r[2]
    S1T = np.zeros((6, 6))
    S1T[:2, :2] = [[0.0, r], [-r, 0.0]]
    A0 = np.ascontiguousarray(A0)
    d = np.ascontiguousarray(d)
    safe = np.where(unstable[:, None, None], 0.0, A0)  # no exponential of an unstable loop
    props = _propagators(safe, d, S1T, np.ascontiguousarray(W), float(h))
    return PointDynamics(betas, A0, d, np.ascontiguousarray(betas[:, 8:10]), unstable, props)


# ----------------------------------------------------------------- the risk, maneuver by maneuver


_NO_EDGES = np.zeros((0, 4))
_NO_STARTS = np.zeros(1, dtype=np.int64)


@dataclass(frozen=True, eq=False)
class RiskModel:
    """What a plan's model-uncertainty risk needs that does not change along it: the
    estimate (``vessel``), the rule's nodes x (N, m) and weights w (N,), the learning problem
    (None: learning off, the points keep the prior's spread), the prediction's step and the
    largest mean heading error inside the model's domain."""

    vessel: VesselModel
    uncertainty: ModelUncertainty
    x: np.ndarray
    w: np.ndarray
    learning: LearningProblem | None
    max_step: float = 0.5
    max_mean_heading: float = 0.5

    @property
    def free(self) -> np.ndarray:
        """(10,) mask of the free parameters."""
        return self.uncertainty.free

    def betas(self, P: np.ndarray) -> np.ndarray:
        """The points' full parameter vectors (N, 10) at covariance P (5.31)."""
        out = np.tile(self.vessel.beta, (len(self.w), 1))
        out[:, self.free] = parameter_points(self.vessel.beta[self.free], P, self.x)
        return out


def risk_model(vessel: VesselModel, uncertainty: ModelUncertainty, *, learning: bool = True,
               max_step: float = 0.5, max_mean_heading: float = 0.5) -> RiskModel:
    """The ``RiskModel`` of a vessel (the estimate) and its free parameters."""
    x, w = hermite_rule(uncertainty.order, len(uncertainty.names))
    lp = learning_problem(vessel, uncertainty.free, uncertainty.covariance,
                          uncertainty.learning_rate_hz) if learning else None
    return RiskModel(vessel, uncertainty, x, w, lp, max_step, max_mean_heading)


@dataclass(frozen=True, eq=False)
class RiskState:
    """The risk after some maneuvers: per point the error's mean (N, 6) and covariance
    (N, 6, 6) after its gates, log P(no hit) (N,) (-inf once lost), the lost and unstable
    masks; the nominal (ungated) error statistics; the convergence state and the predicted
    covariance P the next maneuver's points are mapped by; each point's last gate memory
    (``gate_kernel.gated_leg``), padded (N, L, L + 2) with its size (N,). ``cache`` keeps
    the points' dynamics per controller at this P, shared by every child of one search
    node."""

    mean: np.ndarray
    cov: np.ndarray
    log_clear: np.ndarray
    lost: np.ndarray
    unstable: np.ndarray
    nominal_mean: np.ndarray
    nominal_cov: np.ndarray
    convergence: ConvergenceState | None
    P: np.ndarray
    total_log_clear: float
    memory: np.ndarray
    memory_size: np.ndarray
    cache: dict = field(default_factory=dict, repr=False)

    def dynamics(self, model: RiskModel, ctrl: Controller) -> PointDynamics:
        """The points' true closed loops under ``ctrl`` at this state's P (cached)."""
        out = self.cache.get(id(ctrl))
        if out is None:
            if "betas" not in self.cache:
                self.cache["betas"] = model.betas(self.P)
            out = point_dynamics(model.vessel, self.cache["betas"], ctrl, _noise(model),
                                 model.max_step)
            self.cache[id(ctrl)] = (out, ctrl)  # the controller kept alive with its id
            return out
        return out[0]

    def parameter_sd(self, model: RiskModel) -> dict[str, float]:
        """Each free parameter's predicted sd after these maneuvers."""
        return dict(zip(model.uncertainty.names, np.sqrt(np.diag(self.P)).tolist(), strict=True))


def _noise(model: RiskModel) -> np.ndarray:
    W = np.zeros((6, 6))
    W[:3, :3] = model.vessel.W_nu
    return W


def initial_state(model: RiskModel) -> RiskState:
    """Before the first maneuver: every point at zero error, nothing learned yet."""
    N = len(model.w)
    return RiskState(np.zeros((N, 6)), np.zeros((N, 6, 6)), np.zeros(N), np.zeros(N, bool),
                     np.zeros(N, bool), np.zeros(6), np.zeros((6, 6)),
                     None if model.learning is None else start(model.learning),
                     model.uncertainty.covariance, 0.0, np.tile(NO_MEMORY, (N, 1, 1)),
                     np.full(N, NO_MEMORY.shape[0], dtype=np.int64))


@dataclass(frozen=True, eq=False)
class LegSamples:
    """One maneuver's samples (tau from 0, every ``max_step``): each point's mean (N, S, 6)
    and covariance (N, S, 6, 6) before the gate at each sample, and the nominal's."""

    tau: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    nominal_mean: np.ndarray
    nominal_cov: np.ndarray


def advance(model: RiskModel, state: RiskState, m: Maneuver, ctrl: Controller,
            dyn: ManeuverDynamics, prev_nu: np.ndarray, *, start_time: float, dt_obs: float,
            obstacles: ObstacleMap, footprint: Footprint) -> tuple[RiskState, LegSamples]:
    """The risk after maneuver m (controller ``ctrl`` designed on the estimate, ``dyn`` its
    nominal dynamics) from ``state``: one gated leg per live point on its true closed loop
    at the state's P, one ungated nominal leg, and the convergence prediction over it.
    Raises ValueError where the nominal prediction leaves the model's domain."""
    pts = state.dynamics(model, ctrl)
    h = model.max_step
    index = termination_index(m.letter, m.nu_r)
    term = -1 if index is None else index
    N, S = len(model.w), int(max(0, math.ceil((m.duration - 1e-9) / h)))
    taus = h * np.arange(S)
    f_nominal = np.ascontiguousarray(model.vessel.beta[8:10])
    nom_mean, nom_cov = np.empty((S, 6)), np.empty((S, 6, 6))
    with np.errstate(all="ignore"):
        st, _, n_mean, n_cov, _ = gated_leg(
            state.nominal_mean, np.ascontiguousarray(state.nominal_cov), prev_nu, m.nu_r,
            m.start, m.duration, start_time, dt_obs, h, term, f_nominal, dyn.A0, dyn.d, dyn.W,
            *_step_propagators(dyn, h), 0.5 * footprint.length, 0.5 * footprint.width,
            _NO_EDGES, _NO_STARTS, -math.inf, nom_mean, nom_cov, NO_MEMORY, True)
    if st != OK or not abs(n_mean[HEADING]) < model.max_mean_heading:
        raise ValueError(f"the nominal prediction of maneuver '{m.letter}' leaves the "
                         "model's domain")
    unstable = state.unstable | pts.unstable
    alive = ~(state.lost | unstable)
    out_mean, out_cov = np.zeros((N, S, 6)), np.zeros((N, S, 6, 6))
    edges = obstacles.edges
    with np.errstate(all="ignore"):
        status, lc, mean, cov, memory, memory_size = _point_legs(
            state.mean, state.cov, state.memory, state.memory_size, alive, prev_nu, m.nu_r,
            m.start, m.duration, start_time, dt_obs, h, term, pts.f_global, pts.A0, pts.d,
            dyn.W, *pts.propagators, 0.5 * footprint.length, 0.5 * footprint.width,
            edges.edges, edges.starts, out_mean, out_cov)
    ok = ((status == OK) & np.all(np.isfinite(mean), axis=1)
          & (np.abs(mean[:, HEADING]) < model.max_mean_heading))
    lost = ~ok
    log_clear = np.where(lost, -math.inf, state.log_clear + np.where(lost, 0.0, lc))
    mean = np.where(lost[:, None], state.mean, mean)
    cov = np.where(lost[:, None, None], state.cov, cov)
    with np.errstate(divide="ignore"):
        total = float(np.log(np.dot(model.w, np.exp(log_clear))))
    convergence, P = state.convergence, state.P
    if model.learning is not None:
        leg = advance_leg(convergence, model.learning, m, ctrl, dyn, taus, nom_mean, nom_cov)
        convergence = leg.end
        P = parameter_covariance(convergence, model.learning).cov
    new = RiskState(mean, cov, log_clear, lost, unstable, n_mean, n_cov, convergence, P, total,
                    memory, memory_size)
    return new, LegSamples(taus, out_mean, out_cov, nom_mean, nom_cov)

@dataclass(frozen=True, eq=False)
class PlanRisk:
    """A whole plan's model-uncertainty risk: Phit, and per point its weight, node x_j
    (N, m), Phit_j, whether its true loop went unstable or its prediction left the model's
    domain (both counted as collisions), its free parameters at each maneuver (K, N, m),
    the predicted sd of each free parameter at each maneuver's start and at the plan's end
    (K + 1, m), and each point's predicted mean pose (N, S, 3) at the samples ``t`` (S,),
    whose reference poses are ``ref_pose`` (S, 3)."""

    names: tuple[str, ...]
    p_hit: float
    weights: np.ndarray
    nodes: np.ndarray
    p_hit_points: np.ndarray
    unstable: np.ndarray
    lost: np.ndarray
    betas: np.ndarray
    parameter_sd: np.ndarray
    t: np.ndarray
    mean_pose: np.ndarray
    ref_pose: np.ndarray

    def to_json(self) -> dict:
        """The per-point statistics as JSON-ready lists."""
        return {
            "free": list(self.names), "p_hit": self.p_hit,
            "parameter_sd": {n: self.parameter_sd[:, i].tolist()
                             for i, n in enumerate(self.names)},
            "points": [{"weight": float(w), "node": x.tolist(), "p_hit": float(p),
                        "unstable": bool(u), "lost": bool(lo),
                        "parameters": {n: self.betas[:, j, i].tolist()
                                       for i, n in enumerate(self.names)}}
                       for j, (w, x, p, u, lo) in enumerate(zip(
                           self.weights, self.nodes, self.p_hit_points, self.unstable,
                           self.lost, strict=True))],
        }


def plan_risk(plan: Plan, model: RiskModel, obstacles: ObstacleMap, footprint: Footprint, *,
              dt_obs: float, controllers: tuple[Controller, ...],
              dynamics: tuple[ManeuverDynamics, ...]) -> PlanRisk:
    """``advance`` through every maneuver of ``plan`` (its controllers designed on the
    estimate, and their nominal dynamics), as the planner evaluates it."""
    state = initial_state(model)
    prev_nu = plan.start_nu
    betas, sds, t, poses, refs = [], [np.sqrt(np.diag(state.P))], [], [], []
    free = model.free
    for m, t0, ctrl, dyn in zip(plan.maneuvers, plan.starts, controllers, dynamics,
                                strict=True):
        betas.append(model.betas(state.P)[:, free])
        state, leg = advance(model, state, m, ctrl, dyn, prev_nu, start_time=float(t0),
                             dt_obs=dt_obs, obstacles=obstacles, footprint=footprint)
        sds.append(np.sqrt(np.diag(state.P)))
        prev_nu = m.nu_r
        ref = m.reference(leg.tau)
        c, s = np.cos(ref[:, 2]), np.sin(ref[:, 2])
        ex, ey = leg.mean[..., 3], leg.mean[..., 4]
        poses.append(ref + np.stack([c * ex - s * ey, s * ex + c * ey, leg.mean[..., HEADING]],
                                    axis=-1))
        t.append(t0 + leg.tau)
        refs.append(ref)
    return PlanRisk(
        names=model.uncertainty.names, p_hit=float(-math.expm1(state.total_log_clear)),
        weights=model.w, nodes=model.x, p_hit_points=-np.expm1(state.log_clear),
        unstable=state.unstable, lost=state.lost, betas=np.array(betas),
        parameter_sd=np.array(sds), t=np.concatenate(t), mean_pose=np.concatenate(poses, axis=1),
        ref_pose=np.concatenate(refs))
