"""Predicted parameter convergence: P_N = W E[R^-1] for correlated learning data (thesis 4.2-4.4).

Before a plan is flown, the learner's covariance after N samples is predicted from the plan's
predicted error statistics (Algorithm 5, ``algorithms.error_stats``) and its controllers.

Learning data (4.98)-(4.100). Each learning sample's regressors are phi = [nu; tau; cos psi;
sin psi], a linear function of the reference-local error e0 of its maneuver,

    phi = phi_bar + C_phi,e (e0 - e0_bar),    C_phi,e = [[I, 0], [-K_nu, -K_eta0], [psi rows]]

with mean phi_bar = [nu_r + nu_e_bar; tau_ff - K e0_bar; ...] (4.99) and covariance
C Sigma0 C^T (4.100). The thesis leaves out the wind's regressors (the "1" of its phi); here
cos psi and sin psi are linearised about the mean heading with the Gaussian factor
e^{-sigma^2/2}, so the wind parameters fU, fV can be free too. The free parameters' rows of
each channel (the partitions of ``algorithms.learning``: its ``regressors`` applied to unit
data) map phi to xi, each channel scaled by 1/sqrt(W_c), so that R_xi = sum xi xi^T is the
learner's information Lambda = P^-1 (R / W of (4.34)) without its prior.

Correlation (4.46). Between two samples the error evolves by the closed loop,
e0(t_n) = F e0(t_m) + noise with F = e^{A0 (t_n - t_m)} (and the termination map of 3.6.6 at
a maneuver's end), so cov(phi_n, phi_m) = C_n F Sigma0_m C_m^T: (4.46)'s a^{i-j} Sigma_j with
the exact filter of the closed loop, where (4.101)-(4.103) approximate it in phi space by a
pseudo-inverse (INDEX.md: surge 0.9635 against a true one-step correlation of 0.880).

cov(R_a, R_b) (4.56)-(4.57). For Gaussian data the fourth moments are exact (Isserlis):
cov(phi_n,i phi_n,j, phi_m,k phi_m,l) = [(V + M) (x) (V + M) - M (x) M](I + P) with
V = cov(phi_n, phi_m), M = phi_bar_n phi_bar_m^T. The double sum over samples is carried by
two running sums propagated sample to sample (``add_sample``), which is (4.56)'s sum without
its slowly-varying step (4.90): INDEX.md finds that step 28-42% off from a non-stationary
start, such as every start from rest and every trim switch.

E[R^-1] (4.54)-(4.55), (4.78)-(4.84). The second-order Taylor series of the inverse in the
m(m+1)/2 distinct elements of R about E[R], with the Hessians of 4.3.8 (``inverse_hessians``),
evaluated at the full E[R] including the a priori information W P0^-1 (4.105), which is
deterministic and adds nothing to cov(R_a, R_b). The result never exceeds the prior: R >= R0
in every outcome, so E[R^-1] <= R0^-1, and it is clipped there where the expansion overshoots
(a parameter the plan does not excite keeps its prior).

Incremental: a ``ConvergenceState`` is everything the prediction needs of the past, so a
planner adding one leg calls ``advance_leg`` on the parent's state only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_factor, cho_solve, cholesky, eigh, solve_triangular

from algorithms.control import Controller
from algorithms.error_stats import HEADING, ErrorPrediction, ManeuverDynamics, termination_map
from algorithms.learning import CHANNEL_MASK, LearningData, noise_variance, regressors
from algorithms.maneuvers import Maneuver, Plan
from algorithms.model import N_PARAMS, PARAM_NAMES, VesselModel

PHI: tuple[str, ...] = ("u", "v", "r", "tau_x", "tau_y", "cos_psi", "sin_psi")
"""The learning data vector phi of (4.3) with the wind's regressors."""

N_ERROR = 6


def _frozen(x: np.ndarray) -> np.ndarray:
    out = np.array(x, dtype=float)
    out.flags.writeable = False
    return out


def _regressor_map() -> np.ndarray:
    """(3, 7, 10): the coefficient of phi_j in channel c's regressor of parameter i, from
    ``learning.regressors`` itself (it is linear in the data), so learner and prediction
    share one definition of the partitions (4.5)-(4.8)."""
    eye = np.eye(len(PHI))
    unit = LearningData(nu=eye[:, :3], tau=eye[:, 3:5], cos_psi=eye[:, 5], sin_psi=eye[:, 6],
                        accel=np.zeros((len(PHI), 3)), dt=np.ones(len(PHI)))
    return regressors(unit)


REGRESSOR_MAP = _frozen(_regressor_map())


# ---------------------------------------------------------------------------- the problem


@dataclass(frozen=True, eq=False)
class LearningProblem:
    """What is learned and how: the free parameters, their a priori covariance, the noise.

    ``free`` (10,) bool; ``P0`` (n_free, n_free) the a priori covariance of the free block;
    ``noise`` (3,) the per-channel noise variance W_c of (4.34) at the learning interval;
    ``rate_hz`` the learning-data rate. Derived: ``xi_map`` (d, 7) maps phi to the stacked,
    noise-scaled regressors xi of the channels with free parameters, ``placement`` (d, n_free)
    puts them into the information Lambda = P0^-1 + placement^T R_xi placement, and
    ``same_channel`` (d, d) marks the pairs of xi within one channel (the only products the
    channels' separate regressions (4.30) sum), and ``block_size`` (n_free,) is each
    parameter's m in the inverse-Wishart factor (4.52).
    Build with ``learning_problem``.
    """

    free: np.ndarray
    P0: np.ndarray
    noise: np.ndarray
    rate_hz: float
    xi_map: np.ndarray
    placement: np.ndarray
    same_channel: np.ndarray
    block_size: np.ndarray

    @property
    def names(self) -> tuple[str, ...]:
        """The free parameters' names, in the order of beta."""
        return tuple(n for n, f in zip(PARAM_NAMES, self.free, strict=True) if f)

    @property
    def interval(self) -> float:
        """Seconds covered by one learning sample."""
        return 1.0 / self.rate_hz

    @property
    def prior_information(self) -> np.ndarray:
        """P0^-1 of the free block: the thesis's W P0^-1 per channel, divided by W (4.105)."""
        return cho_solve(cho_factor(self.P0), np.eye(len(self.P0)))


def learning_problem(
    vessel: VesselModel, free: np.ndarray, P0: np.ndarray, rate_hz: float = 1.0
) -> LearningProblem:
    """The learning problem of ``vessel``'s noise for the free parameters (mask (10,)) with the
    a priori covariance P0 (10x10, or the n_free block), data at ``rate_hz``.

    The noise per channel is the learner's own W_c = W_nu,cc / dt + W_s,cc
    (``learning.noise_variance``) at dt = 1 / rate_hz.
    """
    if not (rate_hz > 0 and math.isfinite(rate_hz)):
        raise ValueError(f"learning rate must be a positive number of Hz, got {rate_hz}")
    free = np.array(free, dtype=bool)
    if free.shape != (N_PARAMS,) or not free.any():
        raise ValueError("need a (10,) mask with at least one free parameter")
    P0 = np.asarray(P0, dtype=float)
    if P0.shape == (N_PARAMS, N_PARAMS):
        P0 = P0[np.ix_(free, free)]
    n_free = int(free.sum())
    if P0.shape != (n_free, n_free) or not np.all(np.isfinite(P0)):
        raise ValueError(f"P0 must be 10x10 or {n_free}x{n_free} and finite")
    if np.min(np.linalg.eigvalsh(0.5 * (P0 + P0.T))) <= 0.0:
        raise ValueError("P0 of the free parameters must be positive definite")
    noise = noise_variance(vessel.W_nu, vessel.W_s, np.array([1.0 / rate_hz]))[0]
    column = np.cumsum(free) - 1
    rows, place, channel, size = [], [], [], np.zeros(n_free, dtype=int)
    for c in range(3):
        params = np.flatnonzero(CHANNEL_MASK[c] & free)
        for i in params:
            rows.append(REGRESSOR_MAP[c][:, i] / math.sqrt(noise[c]))
            e = np.zeros(n_free)
            e[column[i]] = 1.0
            place.append(e)
            channel.append(c)
        size[column[params]] = np.maximum(size[column[params]], len(params))
    return LearningProblem(free=_frozen(free).astype(bool), P0=_frozen(0.5 * (P0 + P0.T)),
                           noise=_frozen(noise), rate_hz=float(rate_hz),
                           xi_map=_frozen(np.array(rows)), placement=_frozen(np.array(place)),
                           same_channel=_frozen(np.equal.outer(channel, channel)),
                           block_size=size)


# ----------------------------------------------------------- the moments of R, incrementally


@dataclass(frozen=True, eq=False)
class ConvergenceState:
    """The prediction after n learning samples: all it needs of the past.

    ``moment`` (d, d) = E[R_xi] = sum E[xi xi^T] (4.50); ``cov4`` (d, d, d, d) =
    cov(R_ij, R_kl) (4.56); ``G`` (s d, s d) = sum_m (F X_m) (x) (F X_m) and ``H`` (s d, d) =
    sum_m (F X_m) xi_bar_m^T, the running sums of the cross-covariances (4.46) with every past
    sample, propagated to the present by the error's transition F (s the error's dimension,
    X_m = Sigma_m C_m^T). Frozen arrays: picklable, shareable between a node and its children.
    """

    n: int
    moment: np.ndarray
    cov4: np.ndarray
    G: np.ndarray
    H: np.ndarray


def start(problem: LearningProblem | int, error_dim: int = N_ERROR) -> ConvergenceState:
    """No learning data yet (d regressors, or the problem's)."""
    d = problem if isinstance(problem, int) else problem.xi_map.shape[0]
    s = error_dim
    return ConvergenceState(0, _frozen(np.zeros((d, d))), _frozen(np.zeros((d, d, d, d))),
                            _frozen(np.zeros((s * d, s * d))), _frozen(np.zeros((s * d, d))))


def propagate(state: ConvergenceState, F: np.ndarray) -> ConvergenceState:
    """The running sums carried through the error's transition F (s x s): e -> F e."""
    d = state.moment.shape[0]
    Fk = np.kron(F, np.eye(d))
    return ConvergenceState(state.n, state.moment, state.cov4, _frozen(Fk @ state.G @ Fk.T),
                            _frozen(Fk @ state.H))


def add_sample(
    state: ConvergenceState, C: np.ndarray, mean: np.ndarray, cov: np.ndarray
) -> ConvergenceState:
    """One more sample xi = mean + C e with e ~ N(0, cov) (s x s), correlated with the past
    samples through the running sums (already propagated to this sample's time).

    E[R] gains cov(xi) + mean mean^T (4.50); cov(R_ij, R_kl) gains the sample's own fourth
    moments and, twice (symmetrised), its covariance with every earlier sample by Isserlis'
    theorem with V_nm = C F Sigma_m C_m^T (4.46).
    """
    d = len(mean)
    X = cov @ C.T  # (s, d)
    S = C @ X  # cov(xi_n)
    Ck = np.kron(C, np.eye(d))
    Q = (Ck @ state.G @ Ck.T).reshape(d, d, d, d)  # Q[i,k,j,l] = sum V_ik V_jl
    h = (Ck @ state.H).reshape(d, d, d)  # h[j,l,k] = sum V_jl mean_m,k
    L = Q.transpose(0, 2, 1, 3) + Q.transpose(0, 2, 3, 1)
    L += np.einsum("i,jlk->ijkl", mean, h) + np.einsum("i,jkl->ijkl", mean, h)
    L += np.einsum("j,ilk->ijkl", mean, h) + np.einsum("j,ikl->ijkl", mean, h)
    M = S + np.outer(mean, mean)
    Mm = np.outer(mean, mean)
    D = np.einsum("ik,jl->ijkl", M, M) - np.einsum("ik,jl->ijkl", Mm, Mm)
    D = D + D.transpose(0, 1, 3, 2)
    cov4 = state.cov4 + D + L + L.transpose(2, 3, 0, 1)
    x = X.reshape(-1)
    return ConvergenceState(
        state.n + 1, _frozen(state.moment + M), _frozen(cov4),
        _frozen(state.G + np.outer(x, x)), _frozen(state.H + np.outer(x, mean)),
    )


# ------------------------------------------------------------------------- E[R^-1] (4.3.8)


def _vech_index(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column of each distinct element of a symmetric m x m matrix (4.75)."""
    return np.triu_indices(m)


def inverse_hessians(R: np.ndarray) -> np.ndarray:
    """H_k = d^2 f(r)_k / dr^2 of (4.78)-(4.82): (K, K, K), K = m(m+1)/2.

    r holds the distinct elements of the symmetric R (R11, R12, ..., R22, ... row by row of
    the upper triangle) and f(r) those of R^-1. With S = R^-1 and E_a = dR/dr_a,
    d^2 R^-1 / dr_a dr_b = S E_a S E_b S + S E_b S E_a S.
    """
    m = R.shape[0]
    S = np.linalg.inv(R)
    iu, ju = _vech_index(m)
    K = len(iu)
    E = np.zeros((K, m, m))
    E[np.arange(K), iu, ju] = 1.0
    E[np.arange(K), ju, iu] = 1.0
    SE = np.einsum("pi,aij->apj", S, E)  # S E_a
    SES = SE @ S
    second = np.einsum("apj,bjq->abpq", SE, SES)  # S E_a S E_b S
    full = second + second.transpose(1, 0, 2, 3)
    return np.ascontiguousarray(full[:, :, iu, ju].transpose(2, 0, 1))


def expected_inverse(R_mean: np.ndarray, cov4: np.ndarray) -> np.ndarray:
    """E[R^-1] ~ f(E[R]) + 1/2 sum_ab cov(r_a, r_b) H_ab (4.54)-(4.55), (4.83)-(4.84)."""
    m = R_mean.shape[0]
    iu, ju = _vech_index(m)
    cov_r = cov4[iu, ju][:, iu, ju]
    H = inverse_hessians(R_mean)
    f = np.linalg.inv(R_mean)[iu, ju] + 0.5 * np.einsum("ab,kab->k", cov_r, H)
    out = np.zeros((m, m))
    out[iu, ju] = f
    out[ju, iu] = f
    return out


def _at_most(P: np.ndarray, P0: np.ndarray) -> np.ndarray:
    """P with every direction where it exceeds P0 clipped to P0 (P <= P0 in the PSD order)."""
    L = cholesky(P0, lower=True)
    Y = solve_triangular(L, solve_triangular(L, P, lower=True).T, lower=True)
    w, V = eigh(0.5 * (Y + Y.T))
    if w.max() <= 1.0:
        return P
    LV = L @ V
    return (LV * np.minimum(w, 1.0)) @ LV.T


@dataclass(frozen=True, eq=False)
class ParameterPrediction:
    """Predicted covariance of the free parameters after n samples: correlated (4.54)-(4.55),
    the inverse-Wishart (4.52) for comparison (NaN while N <= m + 1, where it is undefined),
    and the zeroth order E[R]^-1."""

    n: int
    cov: np.ndarray
    cov_iw: np.ndarray
    cov_mean: np.ndarray

    @property
    def std(self) -> np.ndarray:
        """Predicted standard deviation of each free parameter."""
        return np.sqrt(np.diag(self.cov))

    @property
    def std_iw(self) -> np.ndarray:
        """The inverse-Wishart prediction's standard deviations."""
        return np.sqrt(np.diag(self.cov_iw))


def parameter_covariance(state: ConvergenceState, problem: LearningProblem) -> ParameterPrediction:
    """P_N = W E[R^-1] per channel (4.34), here E[Lambda^-1] of the noise-scaled information
    Lambda = P0^-1 + R_xi (4.105), which is the same per channel and the learner's weighted
    least squares where channels share the wind parameters."""
    E, same = problem.placement, problem.same_channel
    R_mean = problem.prior_information + E.T @ (state.moment * same) @ E
    R_mean = 0.5 * (R_mean + R_mean.T)
    cov4 = state.cov4 * same[:, :, None, None] * same[None, None, :, :]
    cov4 = np.einsum("ia,jb,kc,le,ijkl->abce", E, E, E, E, cov4, optimize=True)
    mean_inv = np.linalg.inv(R_mean)
    cov = _at_most(expected_inverse(R_mean, cov4), problem.P0)
    n, m = state.n, problem.block_size
    with np.errstate(divide="ignore", invalid="ignore"):
        factor = np.where(n > m + 1, np.sqrt(n / (n - m - 1.0)), np.nan)
    cov_iw = mean_inv * np.outer(factor, factor)
    return ParameterPrediction(n, _frozen(cov), _frozen(cov_iw), _frozen(mean_inv))


# ------------------------------------------------------------------ the vessel's maneuvers


def learning_data_statistics(
    problem: LearningProblem, m: Maneuver, ctrl: Controller, tau: float,
    mean: np.ndarray, cov: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """C (d, 6) and the mean (d,) of xi = xi_map phi at time tau of maneuver m, from the
    predicted error's mean and covariance there (4.98)-(4.100)."""
    psi = m.start[2] + m.nu_r[2] * tau + mean[HEADING]
    k = math.exp(-0.5 * max(float(cov[HEADING, HEADING]), 0.0))
    c, s = math.cos(psi) * k, math.sin(psi) * k
    C = np.zeros((len(PHI), N_ERROR))
    C[:3, :3] = np.eye(3)
    C[3:5] = -ctrl.K
    C[5, HEADING], C[6, HEADING] = -s, c
    phi = np.concatenate([m.nu_r + mean[:3], ctrl.tau_ff - ctrl.K @ mean, [c, s]])
    return problem.xi_map @ C, problem.xi_map @ phi


def sample_times(duration: float, interval: float) -> np.ndarray:
    """Start times tau of the learning samples of a maneuver: one every ``interval`` from its
    start, a partial interval at its end dropped (as ``sim.learning_runs`` takes them)."""
    return np.arange(0.0, duration - interval + 1e-9, interval) if duration >= interval - 1e-9 \
        else np.zeros(0)


def _interpolate(tau: np.ndarray, x: np.ndarray, at: float) -> np.ndarray:
    """x at time ``at``, linear between the prediction's samples (held beyond the last)."""
    j = int(np.searchsorted(tau, at, side="right")) - 1
    if j >= len(tau) - 1:
        return x[-1]
    w = (at - tau[j]) / (tau[j + 1] - tau[j])
    return (1.0 - w) * x[j] + w * x[j + 1]


@dataclass(frozen=True, eq=False)
class LegConvergence:
    """One maneuver's learning samples: the end of each sample's interval (tau), the state
    after each sample, and the state at the maneuver's end (after its termination map)."""

    tau: np.ndarray
    states: tuple[ConvergenceState, ...]
    end: ConvergenceState


def advance_leg(
    state: ConvergenceState,
    problem: LearningProblem,
    m: Maneuver,
    ctrl: Controller,
    dyn: ManeuverDynamics,
    tau: np.ndarray,
    mean: np.ndarray,
    cov: np.ndarray,
) -> LegConvergence:
    """The prediction through one maneuver, from the state at its start.

    ``tau``, ``mean``, ``cov`` are the maneuver's predicted error samples (Algorithm 5, tau from
    0, before its termination criterion). Each learning sample's statistics are those at the
    middle of its interval (its regressors are interval means), interpolated linearly between
    the prediction's samples; the thesis sums at the prediction's own samples by the
    trapezoidal rule, which ties the learning rate to the prediction's step. Between samples
    the running sums pass through e^{A0 h}, at the end through the termination map (3.6.6).
    """
    interval = problem.interval
    starts = sample_times(m.duration, interval)
    states = []
    now = 0.0
    for t0 in starts.tolist():
        mid = t0 + 0.5 * interval
        state = propagate(state, dyn.cached_integrator(mid - now)[0]) if mid > now else state
        now = mid
        C, xi = learning_data_statistics(problem, m, ctrl, mid, _interpolate(tau, mean, mid),
                                         _interpolate(tau, cov, mid))
        state = add_sample(state, C, xi, _interpolate(tau, cov, mid))
        states.append(state)
    F = dyn.cached_integrator(m.duration - now)[0] if m.duration > now else np.eye(N_ERROR)
    T = termination_map(m.letter, m.nu_r)
    end = propagate(state, F if T is None else T @ F)
    return LegConvergence(starts + interval, tuple(states), end)


@dataclass(frozen=True)
class ConvergencePrediction:
    """Predicted convergence over a plan, one row per learning sample: plan time at the end of
    its interval, maneuver, sample count, predicted sd (correlated, inverse-Wishart, and the
    zeroth order sqrt of E[R]^-1), and the prior's sd; ``maneuver_end`` marks each maneuver's
    last sample."""

    names: tuple[str, ...]
    t: np.ndarray
    maneuver: np.ndarray
    n: np.ndarray
    std: np.ndarray
    std_iw: np.ndarray
    std_mean: np.ndarray
    prior_std: np.ndarray
    maneuver_end: np.ndarray


def predict_convergence(
    plan: Plan,
    controllers: tuple[Controller, ...],
    dynamics: tuple[ManeuverDynamics, ...],
    errors: ErrorPrediction,
    problem: LearningProblem,
) -> ConvergencePrediction:
    """Algorithm 9 and 4.4 over a whole plan, maneuver by maneuver (``advance_leg``), from the
    plan's predicted error statistics ``errors`` (``error_stats.predict``)."""
    state = start(problem)
    rows: list[tuple] = []
    for k, (m, ctrl, dyn) in enumerate(zip(plan.maneuvers, controllers, dynamics, strict=True)):
        sel = (errors.maneuver == k) & (errors.tau < m.duration - 1e-9)
        leg = advance_leg(state, problem, m, ctrl, dyn, errors.tau[sel], errors.mean[sel],
                          errors.cov[sel])
        t0 = plan.starts[k]
        for j, (tau, s) in enumerate(zip(leg.tau.tolist(), leg.states, strict=True)):
            p = parameter_covariance(s, problem)
            rows.append((t0 + tau, k, s.n, p.std, p.std_iw, np.sqrt(np.diag(p.cov_mean)),
                         j == len(leg.states) - 1))
        state = leg.end
    cols = list(zip(*rows, strict=True)) if rows else [()] * 7
    nf = len(problem.names)
    return ConvergencePrediction(
        names=problem.names,
        t=np.array(cols[0], dtype=float),
        maneuver=np.array(cols[1], dtype=int),
        n=np.array(cols[2], dtype=int),
        std=np.array(cols[3], dtype=float).reshape(-1, nf),
        std_iw=np.array(cols[4], dtype=float).reshape(-1, nf),
        std_mean=np.array(cols[5], dtype=float).reshape(-1, nf),
        prior_std=np.sqrt(np.diag(problem.P0)),
        maneuver_end=np.array(cols[6], dtype=bool),
    )
