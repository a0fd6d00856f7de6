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
pseudo-inverse (the thesis notes, ../shared/thesis/INDEX.md: surge 0.9635 against a true
one-step correlation of 0.880).
The learner's regressors are interval means, so a sample's e0 is the mean error over its
interval: Fbar e0(start) + noise, whose covariance with the past goes through Fbar
(``advance_leg``).

cov(R_a, R_b) (4.56)-(4.57). For Gaussian data the fourth moments are exact (Isserlis):
cov(phi_n,i phi_n,j, phi_m,k phi_m,l) = [(V + M) (x) (V + M) - M (x) M](I + P) with
V = cov(phi_n, phi_m), M = phi_bar_n phi_bar_m^T. The double sum over samples is carried by
two running sums propagated sample to sample (``add_sample``), which is (4.56)'s sum without
its slowly-varying step (4.90): the thesis notes find that step 28-42% off from a
non-stationary start, such as every start from rest and every trim switch.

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
from numba import njit
from scipy.linalg import cho_factor, cho_solve

from algorithms.control import Controller
from algorithms.error_stats import (
    HEADING,
    ErrorPrediction,
    ManeuverDynamics,
    covariance_propagator,
    termination_map,
)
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
    noise-scaled regressors xi of the channels with free parameters; xi row i is free
    parameter ``column[i]`` in channel ``channel[i]``, so the information is Lambda = P0^-1 +
    the sum of xi_i xi_j over the pairs in one channel (the channels' separate regressions
    (4.30)) placed at (column[i], column[j]); ``info_prior`` is P0^-1 of the free block (the
    thesis's W P0^-1 per channel, divided by W, 4.105), and ``block_size`` (n_free,) is each
    parameter's m in the inverse-Wishart factor (4.52).
    Build with ``learning_problem``.
    """

    free: np.ndarray
    P0: np.ndarray
    noise: np.ndarray
    rate_hz: float
    xi_map: np.ndarray
    channel: np.ndarray
    column: np.ndarray
    info_prior: np.ndarray
    block_size: np.ndarray

    @property
    def names(self) -> tuple[str, ...]:
        """The free parameters' names, in the order of beta."""
        return tuple(n for n, f in zip(PARAM_NAMES, self.free, strict=True) if f)

    @property
    def interval(self) -> float:
        """Seconds covered by one learning sample."""
        return 1.0 / self.rate_hz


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
    rows, channel, where, size = [], [], [], np.zeros(n_free, dtype=np.int64)
    for c in range(3):
        params = np.flatnonzero(CHANNEL_MASK[c] & free)
        for i in params:
            rows.append(REGRESSOR_MAP[c][:, i] / math.sqrt(noise[c]))
            channel.append(c)
            where.append(column[i])
        size[column[params]] = np.maximum(size[column[params]], len(params))
    P0 = 0.5 * (P0 + P0.T)
    return LearningProblem(free=_frozen(free).astype(bool), P0=_frozen(P0),
                           noise=_frozen(noise), rate_hz=float(rate_hz),
                           xi_map=_frozen(np.array(rows)),
                           channel=_readonly(np.array(channel, dtype=np.int64)),
                           column=_readonly(np.array(where, dtype=np.int64)),
                           info_prior=_frozen(cho_solve(cho_factor(P0), np.eye(n_free))),
                           block_size=_readonly(size))


# ----------------------------------------------------------- the moments of R, incrementally


@dataclass(frozen=True, eq=False)
class ConvergenceState:
    """The prediction after n learning samples: all it needs of the past.

    ``moment`` (d, d) = E[R_xi] = sum E[xi xi^T] (4.50); ``cov4`` (d, d, d, d) =
    cov(R_ij, R_kl) (4.56); ``G`` (s d, s d) = sum_m (F X_m) (x) (F X_m) and ``H`` (s d, d) =
    sum_m (F X_m) xi_bar_m^T, the running sums of the cross-covariances (4.46) with every past
    sample, propagated to the present by the error's transition F (s the error's dimension,
    X_m = Sigma_m C_m^T). The four are read-only views of one frozen array ``packed`` (in that
    order), which a leg's compiled update takes and returns whole: picklable, shareable
    between a node and its children.
    """

    n: int
    packed: np.ndarray
    d: int
    s: int = N_ERROR

    @property
    def moment(self) -> np.ndarray:
        return _views(self.packed, self.d, self.s)[0]

    @property
    def cov4(self) -> np.ndarray:
        return _views(self.packed, self.d, self.s)[1]

    @property
    def G(self) -> np.ndarray:
        return _views(self.packed, self.d, self.s)[2]

    @property
    def H(self) -> np.ndarray:
        return _views(self.packed, self.d, self.s)[3]


@njit(cache=True)
def _views(packed: np.ndarray, d: int, s: int
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """moment, cov4, G and H as views of ``packed`` (``ConvergenceState``)."""
    a, b, c = d * d, d * d + d ** 4, d * d + d ** 4 + (s * d) ** 2
    return (packed[:a].reshape((d, d)), packed[a:b].reshape((d, d, d, d)),
            packed[b:c].reshape((s * d, s * d)), packed[c:].reshape((s * d, d)))


def _packed_size(d: int, s: int) -> int:
    return d * d + d ** 4 + (s * d) ** 2 + s * d * d


def start(problem: LearningProblem | int, error_dim: int = N_ERROR) -> ConvergenceState:
    """No learning data yet (d regressors, or the problem's)."""
    d = problem if isinstance(problem, int) else problem.xi_map.shape[0]
    return ConvergenceState(0, _frozen(np.zeros(_packed_size(d, error_dim))), d, error_dim)


def propagate(state: ConvergenceState, F: np.ndarray) -> ConvergenceState:
    """The running sums carried through the error's transition F (s x s): e -> F e."""
    packed = state.packed.copy()
    _, _, G, H = _views(packed, state.d, state.s)
    _propagate(G, H, np.ascontiguousarray(F, dtype=float))
    return ConvergenceState(state.n, _readonly(packed), state.d, state.s)


def add_sample(
    state: ConvergenceState, C: np.ndarray, mean: np.ndarray, cov: np.ndarray
) -> ConvergenceState:
    """One more sample xi = mean + C e with e ~ N(0, cov) (s x s) the error at the sample's
    time, correlated with the past samples through the running sums (already propagated to
    this sample's time).

    E[R] gains cov(xi) + mean mean^T (4.50); cov(R_ij, R_kl) gains the sample's own fourth
    moments and, twice (symmetrised), its covariance with every earlier sample by Isserlis'
    theorem with V_nm = C F Sigma_m C_m^T (4.46) (``_add``).
    """
    C, mean, cov = (np.ascontiguousarray(x, dtype=float) for x in (C, mean, cov))
    packed = state.packed.copy()
    X = cov @ C.T
    _add(*_views(packed, state.d, state.s), C, mean, C @ X, np.eye(cov.shape[0]), X)
    return ConvergenceState(state.n + 1, _readonly(packed), state.d, state.s)


@njit(cache=True)
def _propagate(G: np.ndarray, H: np.ndarray, F: np.ndarray) -> None:
    """G <- (F (x) I) G (F (x) I)^T, H <- (F (x) I) H in place (indices (alpha, k))."""
    _propagate_into(G, H, F, np.empty(G.shape), np.empty(H.shape))


@njit(cache=True)
def _propagate_into(G: np.ndarray, H: np.ndarray, F: np.ndarray, T: np.ndarray,
                    Hn: np.ndarray) -> None:
    """``_propagate`` with the caller's scratch T (like G) and Hn (like H). G' = (F (x) I) G
    (F (x) I)^T is (F (x) I) applied to the rows of ((F (x) I) G)^T, as G is symmetric: two
    passes of whole-row updates; the result is symmetrised (rounding only)."""
    s = F.shape[0]
    d = G.shape[0] // s
    n = G.shape[0]
    _rows(F, G, T, d)
    _rows(F, H, Hn, d)
    H[:] = Hn
    _rows(F, T.T.copy(), G, d)
    for r in range(n):
        for c in range(r + 1, n):
            x = 0.5 * (G[r, c] + G[c, r])
            G[r, c] = x
            G[c, r] = x


@njit(cache=True)
def _rows(F: np.ndarray, X: np.ndarray, out: np.ndarray, d: int) -> None:
    """out = (F (x) I_d) X: row al*d + k of out is sum_a F[al, a] X[a*d + k]."""
    s = F.shape[0]
    m = X.shape[1]
    out[:] = 0.0
    for al in range(s):
        for a in range(s):
            f = F[al, a]
            if f == 0.0:
                continue
            for k in range(d):
                row, src = al * d + k, a * d + k
                for c in range(m):
                    out[row, c] += f * X[src, c]


@njit(cache=True)
def _add(moment: np.ndarray, cov4: np.ndarray, G: np.ndarray, H: np.ndarray, Cx: np.ndarray,
         mean: np.ndarray, own: np.ndarray, F: np.ndarray, Y: np.ndarray) -> None:
    """One sample in place (``_add_into`` with its own scratch)."""
    d, s = Cx.shape
    _add_into(moment, cov4, G, H, Cx, mean, own, F, Y, np.empty((d * d, s * d)),
              np.empty((d, d, d, d)), np.empty((d, d, d)), np.empty(G.shape), np.empty(H.shape))


@njit(cache=True)
def _add_into(moment: np.ndarray, cov4: np.ndarray, G: np.ndarray, H: np.ndarray,
              Cx: np.ndarray, mean: np.ndarray, own: np.ndarray, F: np.ndarray, Y: np.ndarray,
              CG: np.ndarray, Q: np.ndarray, h: np.ndarray, T: np.ndarray, Hn: np.ndarray
              ) -> None:
    """One sample in place. Its covariance with an earlier sample m is V_nm = Cx P_m, where
    the running sums hold P_m = cov(e_now, xi_m): Q[i,k,j,l] = sum_m V_ik V_jl and
    h[j,l,k] = sum_m V_jl mean_m,k, then the fourth moments of Isserlis' theorem with the
    sample's own covariance ``own``. Then the sums pass through F (e_now -> e_next) and gain
    this sample's P = Y = cov(e_next, xi). CG, Q, h, T, Hn are scratch."""
    d, s = Cx.shape
    n = s * d
    # CG[(i,k), (be,l)] = sum_al Cx[i, al] G[(al,k), (be,l)]
    CG[:] = 0.0
    for i in range(d):
        for al in range(s):
            c = Cx[i, al]
            if c == 0.0:
                continue
            for k in range(d):
                for col in range(n):
                    CG[i * d + k, col] += c * G[al * d + k, col]
    Q[:] = 0.0
    h[:] = 0.0
    for j in range(d):
        for be in range(s):
            c = Cx[j, be]
            if c == 0.0:
                continue
            for i in range(d):
                for k in range(d):
                    for l in range(d):  # noqa: E741
                        Q[i, k, j, l] += c * CG[i * d + k, be * d + l]
            for l in range(d):  # noqa: E741
                for k in range(d):
                    h[j, l, k] += c * H[be * d + l, k]
    # cov(R_ij, R_kl) is symmetric in i-j, k-l and (ij)-(kl): each distinct element once
    for i in range(d):
        for j in range(i, d):
            for k in range(i, d):
                for l in range(k if k > i else j, d):  # noqa: E741
                    Mik = own[i, k] + mean[i] * mean[k]
                    Mjl = own[j, l] + mean[j] * mean[l]
                    Mil = own[i, l] + mean[i] * mean[l]
                    Mjk = own[j, k] + mean[j] * mean[k]
                    own4 = Mik * Mjl + Mil * Mjk - 2.0 * mean[i] * mean[j] * mean[k] * mean[l]
                    cross = (Q[i, k, j, l] + Q[i, l, j, k]
                             + mean[i] * (h[j, l, k] + h[j, k, l])
                             + mean[j] * (h[i, l, k] + h[i, k, l])
                             + Q[k, i, l, j] + Q[k, j, l, i]
                             + mean[k] * (h[l, j, i] + h[l, i, j])
                             + mean[l] * (h[k, j, i] + h[k, i, j]))
                    x = own4 + cross
                    cov4[i, j, k, l] += x
                    if j != i:
                        cov4[j, i, k, l] += x
                    if l != k:
                        cov4[i, j, l, k] += x
                        if j != i:
                            cov4[j, i, l, k] += x
                    if (k, l) != (i, j):
                        cov4[k, l, i, j] += x
                        if l != k:
                            cov4[l, k, i, j] += x
                        if j != i:
                            cov4[k, l, j, i] += x
                            if l != k:
                                cov4[l, k, j, i] += x
    for i in range(d):
        for k in range(d):
            moment[i, k] += own[i, k] + mean[i] * mean[k]
    _propagate_into(G, H, F, T, Hn)
    for al in range(s):
        for k in range(d):
            y = Y[al, k]
            for c in range(d):
                H[al * d + k, c] += y * mean[c]
            for be in range(s):
                for l in range(d):  # noqa: E741
                    G[al * d + k, be * d + l] += y * Y[be, l]


# ------------------------------------------------------------------------- E[R^-1] (4.3.8)


def inverse_hessians(R: np.ndarray) -> np.ndarray:
    """H_k = d^2 f(r)_k / dr^2 of (4.78)-(4.82): (K, K, K), K = m(m+1)/2.

    r holds the distinct elements of the symmetric R (R11, R12, ..., R22, ... row by row of
    the upper triangle) and f(r) those of R^-1. With S = R^-1 and E_a = dR/dr_a,
    d^2 R^-1 / dr_a dr_b = S E_a S E_b S + S E_b S E_a S (``_hessians``).
    """
    return _hessians(np.linalg.inv(np.asarray(R, dtype=float)))


def expected_inverse(R_mean: np.ndarray, cov4: np.ndarray) -> np.ndarray:
    """E[R^-1] ~ f(E[R]) + 1/2 sum_ab cov(r_a, r_b) H_ab (4.54)-(4.55), (4.83)-(4.84), with
    cov4[i, j, k, l] = cov(R_ij, R_kl)."""
    return _expected_inverse(np.ascontiguousarray(R_mean, dtype=float),
                             np.ascontiguousarray(cov4, dtype=float))


@njit(cache=True)
def _vech(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column of each distinct element of a symmetric m x m matrix (4.75)."""
    K = m * (m + 1) // 2
    iu, ju = np.empty(K, np.int64), np.empty(K, np.int64)
    a = 0
    for i in range(m):
        for j in range(i, m):
            iu[a], ju[a] = i, j
            a += 1
    return iu, ju


@njit(cache=True)
def _hessians(S: np.ndarray) -> np.ndarray:
    """The Hessians of ``inverse_hessians`` from S = R^-1."""
    m = S.shape[0]
    iu, ju = _vech(m)
    K = len(iu)
    H = np.zeros((K, K, K))
    for k in range(K):
        p, q = iu[k], ju[k]
        for a in range(K):
            for b in range(K):
                total = 0.0
                # E_a = e_i e_j^T + e_j e_i^T (once on the diagonal); both orders of a, b
                for (i, j) in ((iu[a], ju[a]), (ju[a], iu[a])):
                    for (g, l) in ((iu[b], ju[b]), (ju[b], iu[b])):  # noqa: E741
                        total += S[p, i] * S[j, g] * S[l, q] + S[p, g] * S[l, i] * S[j, q]
                        if iu[b] == ju[b]:
                            break
                    if iu[a] == ju[a]:
                        break
                H[k, a, b] = total
    return H


@njit(cache=True)
def _expected_inverse(R_mean: np.ndarray, cov4: np.ndarray) -> np.ndarray:
    m = R_mean.shape[0]
    S = np.linalg.inv(R_mean)
    H = _hessians(S)
    iu, ju = _vech(m)
    K = len(iu)
    out = S.copy()
    for k in range(K):
        extra = 0.0
        for a in range(K):
            for b in range(K):
                extra += cov4[iu[a], ju[a], iu[b], ju[b]] * H[k, a, b]
        out[iu[k], ju[k]] += 0.5 * extra
        if iu[k] != ju[k]:
            out[ju[k], iu[k]] += 0.5 * extra
    return out


@njit(cache=True)
def _at_most(P: np.ndarray, P0: np.ndarray) -> np.ndarray:
    """P with every direction where it exceeds P0 clipped to P0 (P <= P0 in the PSD order)."""
    try:
        np.linalg.cholesky(P0 - P)
        return P
    except Exception:  # numba raises LinAlgError; it catches only Exception
        pass
    L = np.linalg.cholesky(P0)
    Li = np.linalg.inv(L)
    Y = Li @ P @ Li.T
    w, V = np.linalg.eigh(0.5 * (Y + Y.T))
    if w.max() <= 1.0:
        return P
    LV = L @ V
    return (LV * np.minimum(w, 1.0)) @ LV.T


@njit(cache=True)
def _covariances(moment: np.ndarray, cov4: np.ndarray, channel: np.ndarray,
                 column: np.ndarray, info_prior: np.ndarray, P0: np.ndarray, n: int,
                 block: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``parameter_covariance``'s (correlated, inverse-Wishart, zeroth order): xi row i is
    parameter column[i] in channel channel[i]; only products within a channel count."""
    d, m = moment.shape[0], info_prior.shape[0]
    R_mean = info_prior.copy()
    cov_R = np.zeros((m, m, m, m))
    for i in range(d):
        for j in range(d):
            if channel[i] != channel[j]:
                continue
            R_mean[column[i], column[j]] += moment[i, j]
            for k in range(d):
                for l in range(d):  # noqa: E741
                    if channel[k] == channel[l]:
                        cov_R[column[i], column[j], column[k], column[l]] += cov4[i, j, k, l]
    R_mean = 0.5 * (R_mean + R_mean.T)
    mean_inv = np.linalg.inv(R_mean)
    cov = _at_most(_expected_inverse(R_mean, cov_R), P0)
    factor = np.empty(m)
    for a in range(m):
        factor[a] = np.sqrt(n / (n - block[a] - 1.0)) if n > block[a] + 1 else np.nan
    return cov, mean_inv * np.outer(factor, factor), mean_inv


@njit(cache=True)
def _packed_covariances(packed: np.ndarray, d: int, s: int, channel: np.ndarray,
                        column: np.ndarray, info_prior: np.ndarray, P0: np.ndarray, n: int,
                        block: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``_covariances`` of a packed state (``ConvergenceState``)."""
    moment, cov4, _, _ = _views(packed, d, s)
    return _covariances(moment, cov4, channel, column, info_prior, P0, n, block)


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
    least squares where channels share the wind parameters (``_covariances``)."""
    cov, cov_iw, mean_inv = _packed_covariances(
        state.packed, state.d, state.s, problem.channel, problem.column, problem.info_prior,
        problem.P0, state.n, problem.block_size)
    return ParameterPrediction(state.n, _readonly(cov), _readonly(cov_iw), _readonly(mean_inv))


# ------------------------------------------------------------------ the vessel's maneuvers


def sample_times(duration: float, interval: float) -> np.ndarray:
    """Start times tau of the learning samples of a maneuver: one every ``interval`` from its
    start, a partial interval at its end dropped (as ``tools.learning_runs`` takes them)."""
    if duration < interval - 1e-9:
        return np.zeros(0)
    return np.arange(0.0, duration - interval + 1e-9, interval)


@njit(cache=True)
def _statistics(xi_map: np.ndarray, K: np.ndarray, nu_r: np.ndarray, tau_ff: np.ndarray,
                psi_r: float, mean: np.ndarray, cov: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """C (d, 6) and the mean (d,) of xi = xi_map phi where the reference heading is psi_r and
    the error has this mean and covariance (4.98)-(4.100); cos psi and sin psi linearised at
    the mean heading with the Gaussian factor e^{-sigma^2/2} (exact for their means and
    their covariance with e0)."""
    psi = psi_r + mean[HEADING]
    k = np.exp(-0.5 * max(cov[HEADING, HEADING], 0.0))
    c, s = np.cos(psi) * k, np.sin(psi) * k
    C = np.zeros((7, N_ERROR))
    phi = np.zeros(7)
    for i in range(3):
        C[i, i] = 1.0
        phi[i] = nu_r[i] + mean[i]
    for i in range(2):
        phi[3 + i] = tau_ff[i]
        for j in range(N_ERROR):
            C[3 + i, j] = -K[i, j]
            phi[3 + i] -= K[i, j] * mean[j]
    C[5, HEADING], C[6, HEADING] = -s, c
    phi[5], phi[6] = c, s
    d = xi_map.shape[0]
    Cx, xi = np.zeros((d, N_ERROR)), np.zeros(d)
    for r in range(d):
        for p in range(7):
            w = xi_map[r, p]
            if w != 0.0:
                xi[r] += w * phi[p]
                for j in range(N_ERROR):
                    Cx[r, j] += w * C[p, j]
    return Cx, xi


@njit(cache=True)
def _interpolate(tau: np.ndarray, x: np.ndarray, at: float) -> np.ndarray:
    """x at time ``at``, linear between the prediction's samples (held beyond the last)."""
    j = np.searchsorted(tau, at, side="right") - 1
    if j >= len(tau) - 1:
        return x[len(tau) - 1].copy()
    w = (at - tau[j]) / (tau[j + 1] - tau[j])
    return (1.0 - w) * x[j] + w * x[j + 1]


@njit(cache=True)
def _mul(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A @ B for the small matrices here, without BLAS's per-call overhead."""
    out = np.zeros((A.shape[0], B.shape[1]))
    for i in range(A.shape[0]):
        for k in range(A.shape[1]):
            a = A[i, k]
            if a != 0.0:
                for j in range(B.shape[1]):
                    out[i, j] += a * B[k, j]
    return out


@njit(cache=True)
def _leg(packed: np.ndarray, d: int, xi_map: np.ndarray, K: np.ndarray, nu_r: np.ndarray,
         tau_ff: np.ndarray, psi0: float, interval: float, n: int, tau: np.ndarray,
         mean: np.ndarray, cov: np.ndarray, trans: np.ndarray, keep: bool
         ) -> tuple[np.ndarray, np.ndarray]:
    """``advance_leg``: the packed sums after the leg's n samples (a new array), and after
    each sample if ``keep`` (one row each). ``trans`` stacks the maneuver's Fbar, Qbar, Phi,
    Qhbar and F_end (``_transitions``). One set of scratch arrays serves every sample."""
    s = N_ERROR
    out = packed.copy()
    moment, cov4, G, H = _views(out, d, s)
    Fbar, Qbar, Phi, Qhbar, F_end = trans[0], trans[1], trans[2], trans[3], trans[4]
    FbarT = Fbar.T.copy()
    samples = np.empty((n if keep else 0, out.shape[0]))
    CG, Q, h = np.empty((d * d, s * d)), np.empty((d, d, d, d)), np.empty((d, d, d))
    T, Hn = np.empty(G.shape), np.empty(H.shape)
    for i in range(n):
        t = i * interval
        S0 = _interpolate(tau, cov, t)
        SF = _mul(S0, FbarT)
        S_mean = _mul(Fbar, SF) + Qbar  # cov of the interval's mean error
        Z = _mul(Phi, SF) + Qhbar  # cov(e at the interval's end, its mean)
        C, xi = _statistics(xi_map, K, nu_r, tau_ff, psi0 + nu_r[2] * (t + 0.5 * interval),
                            _interpolate(tau, mean, t + 0.5 * interval), S_mean)
        CT = C.T.copy()
        _add_into(moment, cov4, G, H, _mul(C, Fbar), xi, _mul(C, _mul(S_mean, CT)), Phi,
                  _mul(Z, CT), CG, Q, h, T, Hn)
        if keep:
            samples[i] = out
    _propagate_into(G, H, F_end, T, Hn)
    return out, samples


def _transitions(dyn: ManeuverDynamics, m: Maneuver, interval: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The ends of the maneuver's sample intervals, and what a learning sample's interval
    mean needs of the closed loop (3.61), stacked (5, 6, 6), kept in the maneuver's cache.
    Over an interval h from e_0 the error is e(s) = Phi(s) e_0 + w(s), so its interval mean
    is Fbar e_0 + wbar with Fbar = 1/h int_0^h Phi(s) ds; Qbar = cov(wbar) and Qhbar =
    cov(w(h), wbar) come from the covariance propagator of the error augmented with its
    integral; Phi = e^{A0 h}; F_end carries the error from the last sample's end through the
    termination map (3.6.6) to the maneuver's end."""
    key = ("convergence", m.letter, interval, m.duration)
    out = dyn.cache.get(key)
    if out is None:
        n = len(sample_times(m.duration, interval))
        A = np.zeros((2 * N_ERROR, 2 * N_ERROR))
        A[:N_ERROR, :N_ERROR] = dyn.A0
        A[N_ERROR:, :N_ERROR] = np.eye(N_ERROR)
        W = np.zeros_like(A)
        W[:N_ERROR, :N_ERROR] = dyn.W
        Phi_a, Q_a = covariance_propagator(A, W, interval)
        e, x = slice(0, N_ERROR), slice(N_ERROR, 2 * N_ERROR)
        tail = m.duration - n * interval
        F_end = dyn.cached_integrator(tail)[0] if tail > 0.0 else np.eye(N_ERROR)
        T = termination_map(m.letter, m.nu_r)
        out = (_readonly(interval * np.arange(1.0, n + 1)), np.ascontiguousarray(np.stack([
            Phi_a[x, e] / interval, Q_a[x, x] / interval**2, Phi_a[e, e], Q_a[e, x] / interval,
            F_end if T is None else T @ F_end])))
        dyn.cache[key] = out
    return out


def _readonly(x: np.ndarray) -> np.ndarray:
    x.flags.writeable = False
    return x


@dataclass(frozen=True, eq=False)
class LegConvergence:
    """One maneuver's learning samples: the end of each sample's interval (tau), the state
    after each sample (empty unless asked for), and the state at the maneuver's end (after
    its termination map)."""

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
    *,
    keep_samples: bool = False,
) -> LegConvergence:
    """The prediction through one maneuver, from the state at its start.

    ``tau``, ``mean``, ``cov`` are the maneuver's predicted error samples (Algorithm 5, tau from
    0, before its termination criterion). A learning sample's regressors are means over its
    interval (``tools.learning_runs``, the daemon's learner), so its statistics are those of
    the interval's mean error, exact from the error's covariance at the interval's start
    (``_transitions``); the mean error and the heading are taken at the interval's middle,
    interpolated linearly between the prediction's samples. The thesis sums point
    statistics at the prediction's own samples by the trapezoidal rule, which ties the
    learning rate to the prediction's step and overstates the regressors' spread.
    Compiled (``_leg``); ``keep_samples`` also returns the state after every sample.
    """
    interval = problem.interval
    ends, trans = _transitions(dyn, m, interval)
    n = len(ends)
    packed, samples = _leg(state.packed, state.d, problem.xi_map, ctrl.K, m.nu_r, ctrl.tau_ff,
                           float(m.start[2]), interval, n,
                           np.ascontiguousarray(tau, dtype=float),
                           np.ascontiguousarray(mean, dtype=float),
                           np.ascontiguousarray(cov, dtype=float), trans, keep_samples)
    states = tuple(ConvergenceState(state.n + i + 1, _readonly(row), state.d, state.s)
                   for i, row in enumerate(samples))
    end = ConvergenceState(state.n + n, _readonly(packed), state.d, state.s)
    return LegConvergence(ends, states, end)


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
                          errors.cov[sel], keep_samples=True)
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
