"""Online least-squares learning of the parameter vector beta (thesis 4.1, 4.5).

The model (4.2) splits into three output channels, each linear in its parameters:

    surge  y_u = a11 u + b1 tau_x + fU cos psi + fV sin psi          + w_u + w_su
    sway   y_v = a22 v + a23 r + b2 tau_y - fU sin psi + fV cos psi  + w_v + w_sv
    yaw    y_r = a32 v + a33 r + b3 tau_y                            + w_r + w_sr

with phi = [nu; tau; 1] (4.3) and the global mean force rotated into the body frame sample
by sample (the C_beta matrices of (4.6) evaluated at each sample's heading, so batches need
not hold psi constant). Any subset of beta is free, the rest fixed at their current values
(4.18)-(4.24); a channel without free parameters contributes no rows.

Information form. Each sample's row is weighted by its noise variance W (4.34), and the
estimate carries Lambda = P^-1, the information of its free parameters. Per channel this is
the thesis's R / W: the a priori P0 enters as the equivalent information W P0^-1 (4.28),
each batch adds Phi Phi^T / W, and the covariance is W R^-1 (4.33)-(4.34). The channels
share only fU and fV (surge and sway), so Lambda is block-diagonal by channel whenever
the wind is fixed, and the update is then exactly three independent regressions (4.30);
with the wind free the surge and sway blocks couple through it and the shared estimate is
the weighted least-squares one. Only Lambda and beta are kept between batches, plus the
mission's sufficient statistics for the posterior check of 4.5.

Noise variance (4.34): W_c = var(w_c) + var(w_sc), taken per sample as

    W_c,k = W_nu,cc / dt_k + W_s,cc

The first term is the variance of the process noise averaged over the differencing
interval: the finite difference (nu(t+dt) - nu(t)) / dt contains (1/dt) int w_nu, whose
variance is W_nu / dt for a white intensity W_nu (the vessel file's reading of (A.3),
Table B.1's W = Wc dt). The second is the acceleration-measurement error of (A.4), a
per-sample variance measured from finite-differenced positions, used as is.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.linalg import LinAlgError, cho_factor, cho_solve, solve

from algorithms.model import N_PARAMS, PARAM_INDEX, PARAM_NAMES, ModelError, VesselModel

CHANNELS: tuple[str, ...] = ("surge", "sway", "yaw")
CHANNEL_PARAMS: tuple[tuple[str, ...], ...] = (
    ("a11", "b1", "fU", "fV"),
    ("a22", "a23", "b2", "fU", "fV"),
    ("a32", "a33", "b3"),
)
"""Parameters of each channel (4.5): the rows of C_beta,u, C_beta,v and C_beta,r."""

CHANNEL_MASK = np.array(
    [[name in params for name in PARAM_NAMES] for params in CHANNEL_PARAMS], dtype=bool
)
CHANNEL_MASK.flags.writeable = False

INPUT_GAINS: tuple[str, ...] = ("b1", "b2", "b3")
"""Input gains whose sign an update may not flip."""

StabilityCheck = Callable[[VesselModel], str | None]
"""A closed-loop check of a candidate model: a one-line reason to refuse it, or None."""


def _frozen(array: np.ndarray) -> np.ndarray:
    out = np.array(array, dtype=float)
    out.flags.writeable = False
    return out


def free_mask(names: tuple[str, ...] | list[str]) -> np.ndarray:
    """The boolean selection of the free parameters, C_free of (4.19), from their names."""
    unknown = [n for n in names if n not in PARAM_INDEX]
    if unknown:
        raise ValueError(f"unknown parameter(s) {', '.join(unknown)}; known: {PARAM_NAMES}")
    mask = np.zeros(N_PARAMS, dtype=bool)
    mask[[PARAM_INDEX[n] for n in names]] = True
    return mask


# --------------------------------------------------------------------------- learning data


@dataclass(frozen=True, eq=False)
class LearningData:
    """N learning samples: regressors over each sample interval and measured accelerations.

    ``nu`` (N, 3) and ``tau`` (N, 2) are the phi of (4.3); ``cos_psi`` and ``sin_psi`` (N,)
    rotate (fU, fV) into the body frame (4.6); ``accel`` (N, 3) is y of (4.2); ``dt`` (N,)
    is each sample's differencing interval, which sets its noise variance (4.34).
    """

    nu: np.ndarray
    tau: np.ndarray
    cos_psi: np.ndarray
    sin_psi: np.ndarray
    accel: np.ndarray
    dt: np.ndarray

    def __post_init__(self) -> None:
        n = np.shape(self.accel)[0] if np.ndim(self.accel) == 2 else -1
        shapes = {"nu": (n, 3), "tau": (n, 2), "cos_psi": (n,), "sin_psi": (n,),
                  "accel": (n, 3), "dt": (n,)}
        for name, shape in shapes.items():
            value = _frozen(getattr(self, name))
            if value.shape != shape:
                raise ValueError(f"learning data '{name}' has shape {value.shape}, want {shape}")
            object.__setattr__(self, name, value)
        if np.any(self.dt <= 0.0):
            raise ValueError("learning data intervals dt must be positive")

    def __len__(self) -> int:
        return self.accel.shape[0]

    def is_finite(self) -> bool:
        """True when every number in the batch is finite."""
        return all(
            np.all(np.isfinite(getattr(self, k)))
            for k in ("nu", "tau", "cos_psi", "sin_psi", "accel", "dt")
        )


def _interval_means(t: np.ndarray, x: np.ndarray, every: int) -> np.ndarray:
    """Trapezoid means of x(t) over the intervals between every ``every``-th sample."""
    integral = np.concatenate(
        [np.zeros((1, *x.shape[1:])),
         np.cumsum(0.5 * (x[1:] + x[:-1]) * np.diff(t).reshape(-1, *([1] * (x.ndim - 1))),
                   axis=0)]
    )
    edges = integral[::every]
    return np.diff(edges, axis=0) / np.diff(t[::every]).reshape(-1, *([1] * (x.ndim - 1)))


def accelerations_from_velocity(
    t: np.ndarray, nu: np.ndarray, tau: np.ndarray, psi: np.ndarray, every: int = 1
) -> LearningData:
    """Learning data from sampled body velocities: forward differences of nu (4.2).

    One learning sample per interval between every ``every``-th sample time: the output is
    (nu(t_k+1) - nu(t_k)) / dt_k, the mean of nu_dot over the interval, and the regressors
    are the trapezoid means of nu, tau, cos psi and sin psi over the same interval. For the
    linear model (4.2) that relation is exact whatever the controller did inside the
    interval; with ``every`` > 1 the means use the finer samples in between. The remaining
    error is the correlation of the interval's process noise with the mean regressors, of
    order W_nu dt / 2 against the regressors' spread.
    """
    t = np.asarray(t, dtype=float)
    nu, tau, psi = (np.asarray(x, dtype=float) for x in (nu, tau, psi))
    if t.ndim != 1 or nu.shape != (t.size, 3) or tau.shape != (t.size, 2) or psi.shape != t.shape:
        raise ValueError("need t (n,), nu (n, 3), tau (n, 2), psi (n,) sampled at the same times")
    if every < 1 or t.size < every + 1:
        raise ValueError(f"need at least {every + 1} samples for one learning sample")
    if np.any(np.diff(t) <= 0.0):
        raise ValueError("sample times must increase")
    t_end = t[: (t.size - 1) // every * every + 1]
    edges = nu[: t_end.size][::every]
    dt = np.diff(t_end[::every])
    return LearningData(
        nu=_interval_means(t_end, nu[: t_end.size], every),
        tau=_interval_means(t_end, tau[: t_end.size], every),
        cos_psi=_interval_means(t_end, np.cos(psi[: t_end.size]), every),
        sin_psi=_interval_means(t_end, np.sin(psi[: t_end.size]), every),
        accel=np.diff(edges, axis=0) / dt[:, None],
        dt=dt,
    )


def velocity_from_pose(t: np.ndarray, eta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Body velocities nu = J(psi)^T eta_dot (3.10) at the midpoints of pose samples.

    eta (n, 3) = [X, Y, psi]; heading steps are unwrapped, and each interval is rotated by
    its midpoint heading. Returns the midpoint times (n-1,) and nu (n-1, 3).
    """
    t, eta = np.asarray(t, dtype=float), np.asarray(eta, dtype=float)
    if t.ndim != 1 or eta.shape != (t.size, 3) or t.size < 2:
        raise ValueError("need t (n,) and eta (n, 3) with n >= 2")
    dt = np.diff(t)
    if np.any(dt <= 0.0):
        raise ValueError("sample times must increase")
    dpsi = np.angle(np.exp(1j * np.diff(eta[:, 2])))
    psi_mid = eta[:-1, 2] + 0.5 * dpsi
    dX, dY = np.diff(eta[:, 0]), np.diff(eta[:, 1])
    c, s = np.cos(psi_mid), np.sin(psi_mid)
    nu = np.stack([c * dX + s * dY, -s * dX + c * dY, dpsi], axis=-1) / dt[:, None]
    return 0.5 * (t[1:] + t[:-1]), nu


def accelerations_from_pose(
    t: np.ndarray, eta: np.ndarray, tau: np.ndarray, every: int = 1
) -> LearningData:
    """Learning data from sampled poses: three poses per acceleration, as in (A.4).

    Velocities come from :func:`velocity_from_pose` at the pose midpoints; tau and psi are
    interpolated linearly to those midpoints, then :func:`accelerations_from_velocity`.
    """
    t_mid, nu = velocity_from_pose(t, eta)
    tau = np.asarray(tau, dtype=float)
    if tau.shape != (np.size(t), 2):
        raise ValueError("need tau (n, 2) sampled at the pose times")
    tau_mid = 0.5 * (tau[1:] + tau[:-1])
    psi = np.unwrap(np.asarray(eta, dtype=float)[:, 2])
    psi_mid = 0.5 * (psi[1:] + psi[:-1])
    return accelerations_from_velocity(t_mid, nu, tau_mid, psi_mid, every)


def regressors(data: LearningData) -> np.ndarray:
    """Rows of each channel's regression, beta^T C_beta^T C_phi phi of (4.8): (3, N, 10).

    ``regressors(data)[c] @ beta`` is channel c's predicted acceleration, with (fU, fV)
    rotated by each sample's heading (4.6).
    """
    X = np.zeros((3, len(data), N_PARAMS))
    u, v, r = data.nu.T
    tau_x, tau_y = data.tau.T
    c, s = data.cos_psi, data.sin_psi
    i = PARAM_INDEX
    X[0, :, i["a11"]], X[0, :, i["b1"]], X[0, :, i["fU"]], X[0, :, i["fV"]] = u, tau_x, c, s
    X[1, :, i["a22"]], X[1, :, i["a23"]], X[1, :, i["b2"]] = v, r, tau_y
    X[1, :, i["fU"]], X[1, :, i["fV"]] = -s, c
    X[2, :, i["a32"]], X[2, :, i["a33"]], X[2, :, i["b3"]] = v, r, tau_y
    return X


def noise_variance(W_nu: np.ndarray, W_s: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """Per-sample, per-channel noise variance W_c,k = W_nu,cc / dt_k + W_s,cc (4.34): (N, 3)."""
    return np.diag(W_nu)[None, :] / np.asarray(dt, dtype=float)[:, None] + np.diag(W_s)[None, :]


# ------------------------------------------------------------------- the general regression


def information_update(
    beta0: np.ndarray, info0: np.ndarray, X: np.ndarray, y: np.ndarray, W: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One batch of the general model (4.1) in information form, (4.28).

    (4.28) simplifies to beta = beta0 + (R0 + R1)^-1 Phi1 (Y1 - Y1_hat)^T because
    R0^-1 (I - R1 (R0 + R1)^-1) = (R0 + R1)^-1. Here R = Lambda is normalised by the noise:
    rows X (N, m), outputs y (N,), noise variances W (N,) or a scalar.
    Raises ``scipy.linalg.LinAlgError`` when the new information is not positive definite.
    """
    X = np.asarray(X, dtype=float)
    Xw = X / np.broadcast_to(np.asarray(W, dtype=float), (X.shape[0],))[:, None]
    info = info0 + Xw.T @ X
    info = 0.5 * (info + info.T)
    beta = beta0 + solve(info, Xw.T @ (np.asarray(y, dtype=float) - X @ beta0), assume_a="pos")
    return beta, info


def posterior_factor(sq_error: float, noise_sum: float, trace: float) -> float:
    """alpha of (4.118), bounded below by 1.

    ``sq_error`` is Y~ Y~^T, the squared prediction error of the final estimate over the
    mission (4.113); ``noise_sum`` is N W (the sum of the samples' W); ``trace`` is
    Tr(Phi^T P_N Phi). With no excitation (trace 0) there is no evidence and alpha is 1.
    """
    if not trace > 0.0:
        return 1.0
    return max(1.0, (sq_error - noise_sum) / trace)


# ------------------------------------------------------------------------ the vessel learner


@dataclass(frozen=True, eq=False)
class ParameterEstimate:
    """beta_hat with the information Lambda = P^-1 of its free parameters.

    ``free`` (10,) bool selects the free parameters; ``info`` is (n_free, n_free). Fixed
    parameters have zero variance in :attr:`cov`.
    """

    beta: np.ndarray
    free: np.ndarray
    info: np.ndarray

    def __post_init__(self) -> None:
        beta, free = _frozen(self.beta), np.array(self.free, dtype=bool)
        info = _frozen(self.info)
        n = int(free.sum())
        if beta.shape != (N_PARAMS,) or free.shape != (N_PARAMS,) or info.shape != (n, n):
            raise ValueError("estimate needs beta (10,), free (10,) and info (n_free, n_free)")
        free.flags.writeable = False
        object.__setattr__(self, "beta", beta)
        object.__setattr__(self, "free", free)
        object.__setattr__(self, "info", info)

    @property
    def cov(self) -> np.ndarray:
        """The 10x10 parameter covariance: Lambda^-1 on the free block, zero elsewhere."""
        P = np.zeros((N_PARAMS, N_PARAMS))
        if self.free.any():
            P[np.ix_(self.free, self.free)] = cho_solve(
                cho_factor(self.info), np.eye(int(self.free.sum()))
            )
        return P

    @property
    def std(self) -> np.ndarray:
        """Standard deviation of each parameter (zero for fixed ones)."""
        return np.sqrt(np.diag(self.cov))


def a_priori(beta0: np.ndarray, P0: np.ndarray, free: np.ndarray) -> ParameterEstimate:
    """The estimate before any data: beta0 with information P0^-1 on the free block.

    This is the thesis's equivalent initial information R0 = W P0^-1 (4.28, 4.109) per
    channel, before normalising by W. P0 is 10x10; its free block must be positive definite.
    """
    free = np.asarray(free, dtype=bool)
    P0 = np.asarray(P0, dtype=float)
    if P0.shape != (N_PARAMS, N_PARAMS):
        raise ValueError("P0 must be 10x10")
    block = P0[np.ix_(free, free)]
    try:
        info = cho_solve(cho_factor(block), np.eye(block.shape[0])) if free.any() else block
    except LinAlgError:
        names = [n for n, f in zip(PARAM_NAMES, free, strict=True) if f]
        raise ValueError(
            f"a priori covariance of the free parameters {names} is not positive definite"
        ) from None
    return ParameterEstimate(beta=beta0, free=free, info=0.5 * (info + info.T))


def _active_channels(free: np.ndarray) -> list[int]:
    return [c for c in range(3) if np.any(CHANNEL_MASK[c] & free)]


def batch_update(
    estimate: ParameterEstimate, data: LearningData, W_nu: np.ndarray, W_s: np.ndarray
) -> ParameterEstimate:
    """One maneuver's batch update of the free parameters, (4.29)-(4.31) and (4.24).

    Fixed parameters move the outputs to Y' = Y - beta_bar^T I_fixed Phi (4.23); channels
    with no free parameter are skipped. Raises ``LinAlgError`` if the information is not
    positive definite (parameters neither known a priori nor excited).
    """
    channels = _active_channels(estimate.free)
    if not channels or len(data) == 0:
        return estimate
    X, W = regressors(data), noise_variance(W_nu, W_s, data.dt)
    free, beta = estimate.free, estimate.beta
    rows = np.concatenate([X[c][:, free] for c in channels])
    outputs = np.concatenate([data.accel[:, c] - X[c][:, ~free] @ beta[~free] for c in channels])
    weights = np.concatenate([W[:, c] for c in channels])
    beta_free, info = information_update(beta[free], estimate.info, rows, outputs, weights)
    new_beta = beta.copy()
    new_beta[free] = beta_free
    return ParameterEstimate(beta=new_beta, free=free, info=info)


@dataclass(frozen=True, eq=False)
class MissionStatistics:
    """Sufficient statistics of one mission's data for the prediction error (4.113)-(4.118).

    Per channel: xx = sum x x^T, xy = sum x y, yy = sum y^2 over the regressor rows x (10,)
    of :func:`regressors`, noise = sum W, n = sample count. No samples are kept.
    """

    xx: np.ndarray
    xy: np.ndarray
    yy: np.ndarray
    noise: np.ndarray
    n: np.ndarray

    @staticmethod
    def empty() -> MissionStatistics:
        """No data yet."""
        return MissionStatistics(
            np.zeros((3, N_PARAMS, N_PARAMS)), np.zeros((3, N_PARAMS)), np.zeros(3),
            np.zeros(3), np.zeros(3),
        )

    def add(self, data: LearningData, W_nu: np.ndarray, W_s: np.ndarray) -> MissionStatistics:
        """These statistics with one more batch."""
        X, W = regressors(data), noise_variance(W_nu, W_s, data.dt)
        y = data.accel.T
        return MissionStatistics(
            self.xx + np.einsum("cni,cnj->cij", X, X),
            self.xy + np.einsum("cni,cn->ci", X, y),
            self.yy + np.sum(y**2, axis=1),
            self.noise + W.sum(axis=0),
            self.n + len(data),
        )

    def squared_error(self, beta: np.ndarray) -> np.ndarray:
        """Y~ Y~^T of (4.113) per channel for the estimate beta: (3,)."""
        return self.yy - 2.0 * self.xy @ beta + np.einsum("i,cij,j->c", beta, self.xx, beta)


@dataclass(frozen=True, eq=False)
class Learner:
    """The learner during a mission: the vessel (noise, template for candidates), the a
    priori estimate of this mission, the current estimate and the mission's statistics."""

    vessel: VesselModel
    prior: ParameterEstimate
    estimate: ParameterEstimate
    mission: MissionStatistics


@dataclass(frozen=True, eq=False)
class Update:
    """Result of one maneuver: the learner after it, and why the update was refused (or None)."""

    learner: Learner
    refused: str | None


@dataclass(frozen=True, eq=False)
class Posterior:
    """End of a mission (4.5.2): the final estimate with P_N, alpha per channel (NaN for a
    channel without free parameters), and the adjusted estimate for the next mission."""

    final: ParameterEstimate
    alpha: np.ndarray
    adjusted: ParameterEstimate


def start_mission(vessel: VesselModel, prior: ParameterEstimate) -> Learner:
    """A learner at the start of a mission, with ``prior`` as the a priori estimate."""
    return Learner(vessel, prior, prior, MissionStatistics.empty())


def _refusal(old: ParameterEstimate, new: ParameterEstimate) -> str | None:
    if not (np.all(np.isfinite(new.beta)) and np.all(np.isfinite(new.info))):
        return "update is not finite"
    for name in INPUT_GAINS:
        i = PARAM_INDEX[name]
        if old.beta[i] * new.beta[i] < 0.0 or (old.beta[i] != 0.0 and new.beta[i] == 0.0):
            return f"update flips the sign of {name} ({old.beta[i]:.4g} -> {new.beta[i]:.4g})"
    return None


def learn(
    learner: Learner, data: LearningData, stability_check: StabilityCheck | None = None
) -> Update:
    """Learn from one maneuver's data, guarded (4.30).

    The update is refused, and the current estimate stays in force, when it is not finite,
    when it flips the sign of an input gain b1, b2 or b3, when the new beta is not a vessel
    (``ModelError``), or when ``stability_check`` of the candidate model returns a reason.
    Finite data count towards the mission's prediction error either way: they are
    measurements of the true plant, which is what the posterior check of 4.5 judges.
    """
    if not data.is_finite():
        return Update(learner, "learning data are not finite")
    vessel = learner.vessel
    mission = learner.mission.add(data, vessel.W_nu, vessel.W_s)
    kept = Learner(vessel, learner.prior, learner.estimate, mission)
    try:
        candidate = batch_update(learner.estimate, data, vessel.W_nu, vessel.W_s)
    except LinAlgError:
        return Update(kept, "information is not positive definite: free parameters not excited")
    except ValueError:
        return Update(kept, "update is not finite")
    reason = _refusal(learner.estimate, candidate)
    if reason is None:
        try:
            model = vessel.with_beta(candidate.beta)
        except ModelError as exc:
            reason = str(exc)
        else:
            reason = stability_check(model) if stability_check is not None else None
            reason = None if reason is None else f"closed-loop check: {reason}"
    if reason is not None:
        return Update(kept, reason)
    return Update(Learner(vessel, learner.prior, candidate, mission), None)


def end_mission(learner: Learner) -> Posterior:
    """The posterior adjustment of 4.5.2 on the mission's data.

    Per channel c with free parameters: alpha_c of (4.118) from the final estimate's
    prediction error, bounded below by 1. The adjusted covariance scales each free
    parameter by the alpha of its channel, P_post = S P_N S with S = diag(sqrt(alpha))
    (4.117); fU and fV, shared by surge and sway, take the larger of the two. For
    block-diagonal P_N this is exactly P_post,c = alpha_c P_N,c.
    """
    final = learner.estimate
    free, stats = final.free, learner.mission
    P_free = final.cov[np.ix_(free, free)]
    sq_error = stats.squared_error(final.beta)
    alpha = np.full(3, np.nan)
    for c in _active_channels(free):
        trace = float(np.sum(P_free * stats.xx[c][np.ix_(free, free)]))
        alpha[c] = posterior_factor(float(sq_error[c]), float(stats.noise[c]), trace)
    param_alpha = np.array([
        np.nanmax(np.where(CHANNEL_MASK[:, i], alpha, np.nan)) if free[i] else 1.0
        for i in range(N_PARAMS)
    ])
    scale = 1.0 / np.sqrt(param_alpha[free])
    adjusted = ParameterEstimate(
        beta=final.beta, free=free, info=final.info * np.outer(scale, scale)
    )
    return Posterior(final=final, alpha=alpha, adjusted=adjusted)
