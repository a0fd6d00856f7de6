"""Least-squares learning (thesis 4.1, 4.5) against independent truths: numpy's lstsq on
all the data at once, the literal update (4.28), scipy's ODE integrator, circle kinematics."""

from __future__ import annotations

import importlib.util
import pickle
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import solve_continuous_are

from algorithms import learning as lrn
from algorithms.model import PARAM_INDEX, PARAM_NAMES, VesselModel, f_body, load_vessel

VESSEL = load_vessel("icebreaker")
Q_LQR, R_LQR = np.diag([2.0, 2.0, 2.0]), np.diag([0.05, 0.05])
MIN_DECAY = 0.01
"""Slowest closed-loop decay (1/s) the test check accepts."""


def lqr_check(model: VesselModel) -> str | None:
    """A genuine closed-loop check: LQR on the candidate's (a, b), poles of a - b K."""
    try:
        P = solve_continuous_are(model.a, model.b, Q_LQR, R_LQR)
    except (np.linalg.LinAlgError, ValueError) as exc:
        return f"LQR design failed: {exc}"
    K = np.linalg.solve(R_LQR, model.b.T @ P)
    worst = float(np.max(np.linalg.eigvals(model.a - model.b @ K).real))
    if worst >= -MIN_DECAY:
        return f"slowest LQR closed-loop pole {worst:.3g} 1/s is not below {-MIN_DECAY:g}"
    return None


def random_batch(rng: np.random.Generator, beta: np.ndarray, n: int) -> lrn.LearningData:
    """Samples of the linear model (4.2) with random regressors, headings and intervals."""
    nu = rng.normal(0.0, [0.15, 0.02, 0.15], size=(n, 3))
    tau = rng.normal(0.0, [0.15, 0.3], size=(n, 2))
    psi = rng.uniform(-np.pi, np.pi, n)
    dt = rng.uniform(0.5, 1.5, n)
    data = lrn.LearningData(nu, tau, np.cos(psi), np.sin(psi), np.zeros((n, 3)), dt)
    W = lrn.noise_variance(VESSEL.W_nu, VESSEL.W_s, dt)
    noise = rng.normal(size=(n, 3)) * np.sqrt(W)
    accel = np.einsum("cni,i->nc", lrn.regressors(data), beta) + noise
    return lrn.LearningData(nu, tau, np.cos(psi), np.sin(psi), accel, dt)


def random_prior(rng: np.random.Generator, free: np.ndarray) -> lrn.ParameterEstimate:
    A = rng.normal(size=(10, 10)) * 0.05
    P0 = A @ A.T + np.diag(rng.uniform(1e-4, 1e-2, 10))
    beta0 = VESSEL.beta + rng.normal(size=10) * 0.02
    return lrn.a_priori(beta0, P0, free)


def lstsq_fit(prior: lrn.ParameterEstimate, batches: list[lrn.LearningData]):
    """All data at once: weighted rows of every channel with free parameters, the prior as
    extra rows chol(Lambda0)^T (beta - beta0) = 0, solved by numpy's lstsq."""
    free, beta0 = prior.free, prior.beta
    chol = np.linalg.cholesky(prior.info)
    rows, rhs = [chol.T], [chol.T @ beta0[free]]
    for data in batches:
        X = lrn.regressors(data)
        W = lrn.noise_variance(VESSEL.W_nu, VESSEL.W_s, data.dt)
        for c in range(3):
            if not np.any(lrn.CHANNEL_MASK[c] & free):
                continue
            s = 1.0 / np.sqrt(W[:, c])
            rows.append(X[c][:, free] * s[:, None])
            rhs.append((data.accel[:, c] - X[c][:, ~free] @ beta0[~free]) * s)
    A, y = np.vstack(rows), np.concatenate(rhs)
    beta_free = np.linalg.lstsq(A, y, rcond=None)[0]
    return beta_free, np.linalg.inv(A.T @ A)


FREE_SETS = {
    "surge": ("a11", "b1"),
    "sway": ("a22", "a23", "b2"),
    "yaw": ("a32", "a33", "b3"),
    "size1": ("b3",),
    "size2": ("a11", "fV"),
    "size4": ("b1", "a23", "a33", "fU"),
    "size10": PARAM_NAMES,
}


@pytest.mark.parametrize("n_batches", [1, 3, 8])
@pytest.mark.parametrize("free_set", FREE_SETS.values(), ids=FREE_SETS.keys())
def test_batches_equal_one_least_squares_fit(free_set: tuple[str, ...], n_batches: int) -> None:
    rng = np.random.default_rng(len(free_set) * 100 + n_batches)
    free = lrn.free_mask(free_set)
    prior = random_prior(rng, free)
    truth = VESSEL.beta * rng.uniform(0.5, 1.5, 10) + np.r_[np.zeros(8), 0.01, -0.02]
    sizes = rng.integers(1, 25, n_batches)
    batches = [random_batch(rng, truth, int(n)) for n in sizes]
    est = prior
    for data in batches:
        est = lrn.batch_update(est, data, VESSEL.W_nu, VESSEL.W_s)
    beta_ref, cov_ref = lstsq_fit(prior, batches)
    np.testing.assert_allclose(est.beta[free], beta_ref, rtol=1e-9, atol=0)
    np.testing.assert_allclose(est.cov[np.ix_(free, free)], cov_ref, rtol=1e-9, atol=1e-18)
    np.testing.assert_array_equal(est.beta[~free], prior.beta[~free])
    assert np.all(est.cov[~free] == 0.0) and np.all(est.cov[:, ~free] == 0.0)


def test_update_is_the_literal_thesis_equation() -> None:
    """(4.28) as printed, with R0 = W P0^-1 and explicit inverses, on the general model."""
    rng = np.random.default_rng(428)
    m, n, W = 3, 12, 0.7
    Phi1, Y1 = rng.normal(size=(m, n)), rng.normal(size=n)
    beta0, P0 = rng.normal(size=m), np.diag([0.5, 2.0, 1.0])
    R0, R1 = W * np.linalg.inv(P0), Phi1 @ Phi1.T
    inv = np.linalg.inv
    thesis = beta0 + inv(R0) @ (np.eye(m) - R1 @ inv(R0 + R1)) @ Phi1 @ (Y1 - beta0 @ Phi1)
    beta, info = lrn.information_update(beta0, inv(P0), Phi1.T, Y1, W)
    np.testing.assert_allclose(beta, thesis, rtol=1e-12)
    np.testing.assert_allclose(inv(info), W * inv(R0 + R1), rtol=1e-12)  # P = W R^-1 (4.33)


def test_channels_without_free_parameters_are_skipped() -> None:
    rng = np.random.default_rng(5)
    free = lrn.free_mask(["b3"])
    prior = lrn.a_priori(VESSEL.beta, np.eye(10) * 0.05**2, free)
    data = random_batch(rng, VESSEL.beta, 20)
    garbage = lrn.LearningData(data.nu, data.tau, data.cos_psi, data.sin_psi,
                             data.accel * [1e3, -1e3, 1.0], data.dt)
    a = lrn.batch_update(prior, data, VESSEL.W_nu, VESSEL.W_s)
    b = lrn.batch_update(prior, garbage, VESSEL.W_nu, VESSEL.W_s)
    np.testing.assert_array_equal(a.beta, b.beta)
    post = lrn.end_mission(lrn.learn(lrn.start_mission(VESSEL, prior), data).learner)
    assert np.isnan(post.alpha[:2]).all() and post.alpha[2] >= 1.0
    nothing = lrn.a_priori(VESSEL.beta, np.zeros((10, 10)), np.zeros(10, dtype=bool))
    assert lrn.batch_update(nothing, data, VESSEL.W_nu, VESSEL.W_s) is nothing


def test_global_wind_is_rotated_into_each_sample() -> None:
    """Noise-free samples of (4.2) with f_body from model.py at varied headings: the learner
    recovers fU, fV (and everything else) exactly from a vague prior."""
    rng = np.random.default_rng(6)
    truth = VESSEL.beta.copy()
    truth[PARAM_INDEX["fU"]], truth[PARAM_INDEX["fV"]] = 0.004, -0.003
    n = 40
    nu, tau = rng.normal(size=(n, 3)) * 0.1, rng.normal(size=(n, 2)) * 0.2
    psi = np.linspace(-3, 3, n)
    model = VESSEL.with_beta(truth)
    accel = nu @ model.a.T + tau @ model.b.T + model.f_body(psi)
    data = lrn.LearningData(nu, tau, np.cos(psi), np.sin(psi), accel, np.ones(n))
    prior = lrn.a_priori(np.r_[VESSEL.beta[:8], 0.0, 0.0], np.eye(10) * 1e8, np.ones(10, bool))
    est = lrn.batch_update(prior, data, VESSEL.W_nu, VESSEL.W_s)
    np.testing.assert_allclose(est.beta, truth, atol=1e-8)


def test_finite_differences_of_velocity_are_exact_for_the_linear_model() -> None:
    """Integrate (4.2) under a feedback law with scipy; the interval relation
    y = a nu_bar + b tau_bar + f_bar holds to the trapezoid error of the fine samples."""
    truth = VESSEL.beta.copy()
    truth[PARAM_INDEX["fU"]] = 0.002
    model = VESSEL.with_beta(truth)
    K = np.array([[5.0, 0, 0], [0, 0, -6.0]])

    def tau_of(t, nu):
        return np.array([0.13 + 0.1 * np.sin(0.7 * t), -0.3 * np.cos(0.3 * t)]) - K @ nu

    def rhs(t, x):
        nu, psi = x[:3], x[3]
        return np.r_[model.a @ nu + model.b @ tau_of(t, nu) + f_body(truth, psi), nu[2]]

    t = np.linspace(0.0, 20.0, 20 * 40 + 1)
    sol = solve_ivp(rhs, (0, 20), [0.0, 0.0, 0.0, 0.3], t_eval=t, rtol=1e-11, atol=1e-13)
    nu, psi = sol.y[:3].T, sol.y[3]
    tau = np.array([tau_of(ti, ni) for ti, ni in zip(t, nu, strict=True)])
    data = lrn.accelerations_from_velocity(t, nu, tau, psi, every=40)
    assert len(data) == 20 and np.allclose(data.dt, 1.0)
    predicted = np.einsum("cni,i->nc", lrn.regressors(data), truth)
    scale = np.abs(data.accel).max()
    np.testing.assert_allclose(data.accel, predicted, atol=1e-4 * scale)
    coarse = lrn.accelerations_from_velocity(t[::40], nu[::40], tau[::40], psi[::40])
    np.testing.assert_allclose(coarse.accel, data.accel, rtol=1e-12)


def test_velocity_and_acceleration_from_poses_on_a_circle() -> None:
    """Constant (U, R) traces a circle: the chord along the midpoint heading gives
    u = U sinc(R dt / 2), v = 0, r = R; accelerations vanish. Headings are wrapped."""
    U, R, dt = 0.15, np.deg2rad(9.0), 0.6
    t = np.arange(0.0, 60.0, dt)
    psi = R * t + 0.4
    X = U / R * (np.sin(psi) - np.sin(0.4))
    Y = -U / R * (np.cos(psi) - np.cos(0.4))
    eta = np.stack([X, Y, np.angle(np.exp(1j * psi))], axis=-1)
    _, nu = lrn.velocity_from_pose(t, eta)
    expected_u = U * np.sinc(R * dt / 2 / np.pi)
    np.testing.assert_allclose(nu, np.tile([expected_u, 0.0, R], (t.size - 1, 1)), atol=1e-12)
    data = lrn.accelerations_from_pose(t, eta, np.tile([0.13, -0.31], (t.size, 1)))
    assert len(data) == t.size - 2
    np.testing.assert_allclose(data.accel, 0.0, atol=1e-12)
    np.testing.assert_allclose(np.arctan2(data.sin_psi, data.cos_psi),
                               np.angle(np.exp(1j * (psi[1:-1]))), atol=2e-3)


def test_posterior_factor_from_statistics_equals_the_explicit_prediction_error() -> None:
    """alpha from the kept sufficient statistics equals (4.118) on all the mission's data."""
    rng = np.random.default_rng(118)
    free = lrn.free_mask(["a33", "b3", "a11"])
    prior = lrn.a_priori(VESSEL.beta, np.diag(np.full(10, 1e-4)), free)
    moved = VESSEL.beta * np.where(np.arange(10) == PARAM_INDEX["b3"], 2.0, 1.0)
    batches = [random_batch(rng, moved, 15) for _ in range(4)]
    learner = lrn.start_mission(VESSEL, prior)
    for data in batches:
        learner = lrn.learn(learner, data).learner
    post = lrn.end_mission(learner)
    P_N = post.final.cov
    for c in (0, 2):
        X = np.vstack([lrn.regressors(d)[c] for d in batches])
        y = np.concatenate([d.accel[:, c] for d in batches])
        W = np.concatenate([lrn.noise_variance(VESSEL.W_nu, VESSEL.W_s, d.dt)[:, c]
                            for d in batches])
        err = X @ post.final.beta - y
        expected = max(1.0, (err @ err - W.sum()) / np.trace(X @ P_N @ X.T))
        assert post.alpha[c] == pytest.approx(expected, rel=1e-9)
    assert post.alpha[2] > 5.0  # b3 doubled against a confident prior
    assert np.isnan(post.alpha[1])
    cov = post.adjusted.cov
    yaw = [PARAM_INDEX["a33"], PARAM_INDEX["b3"]]
    np.testing.assert_allclose(cov[np.ix_(yaw, yaw)], post.alpha[2] * P_N[np.ix_(yaw, yaw)],
                               rtol=1e-12)
    i = PARAM_INDEX["a11"]
    assert cov[i, i] == pytest.approx(post.alpha[0] * P_N[i, i], rel=1e-12)


def test_shared_wind_takes_the_larger_alpha() -> None:
    rng = np.random.default_rng(7)
    free = lrn.free_mask(["a11", "a22", "fU", "fV"])
    prior = lrn.a_priori(VESSEL.beta, np.diag(np.full(10, 1e-4)), free)
    moved = VESSEL.beta.copy()
    moved[PARAM_INDEX["a23"]] += 1.0  # a fixed sway parameter is wrong
    learner = lrn.start_mission(VESSEL, prior)
    for _ in range(3):
        learner = lrn.learn(learner, random_batch(rng, moved, 30)).learner
    post = lrn.end_mission(learner)
    assert post.alpha[1] > post.alpha[0]
    a_u, a_v = post.alpha[0], post.alpha[1]
    s = np.sqrt([a_u, a_v, max(a_u, a_v), max(a_u, a_v)])  # a11, a22, fU, fV
    P_N = post.final.cov[np.ix_(free, free)]
    np.testing.assert_allclose(post.adjusted.cov[np.ix_(free, free)], P_N * np.outer(s, s),
                               rtol=1e-10)


def test_guard_refuses_a_sign_flip_and_keeps_the_estimate() -> None:
    rng = np.random.default_rng(8)
    free = lrn.free_mask(["b3"])
    prior = lrn.a_priori(VESSEL.beta, np.eye(10) * 0.1**2, free)
    flipped = VESSEL.beta.copy()
    flipped[PARAM_INDEX["b3"]] = 0.08
    learner = lrn.start_mission(VESSEL, prior)
    update = lrn.learn(learner, random_batch(rng, flipped, 400), lqr_check)
    assert update.refused is not None and "sign of b3" in update.refused
    assert update.learner.estimate is learner.estimate
    assert update.learner.mission.n[2] == 400  # the measurements still count towards alpha
    bad = random_batch(rng, VESSEL.beta, 5)
    nan = lrn.LearningData(bad.nu, bad.tau, bad.cos_psi, bad.sin_psi, bad.accel * np.nan, bad.dt)
    update = lrn.learn(learner, nan, lqr_check)
    assert update.refused == "learning data are not finite" and update.learner is learner


def test_guard_runs_the_closed_loop_check() -> None:
    """Data from a vessel whose yaw is nearly unactuated and marginally damped: the LQR on
    that estimate cannot make yaw decay, so the check refuses it; sane data pass."""
    rng = np.random.default_rng(9)
    free = lrn.free_mask(["a32", "a33", "b3", "b2"])
    prior = lrn.a_priori(VESSEL.beta, np.eye(10) * 1.0, free)
    weak = VESSEL.beta.copy()
    for name, value in (("a32", 0.0), ("a33", 0.002), ("b3", -1e-6), ("b2", 1e-6)):
        weak[PARAM_INDEX[name]] = value
    assert lqr_check(VESSEL.with_beta(weak)) is not None
    assert lqr_check(VESSEL) is None

    def noise_free(beta: np.ndarray) -> lrn.LearningData:
        data = random_batch(rng, beta, 400)
        accel = np.einsum("cni,i->nc", lrn.regressors(data), beta)
        return lrn.LearningData(data.nu, data.tau, data.cos_psi, data.sin_psi, accel, data.dt)

    learner = lrn.start_mission(VESSEL, prior)
    update = lrn.learn(learner, noise_free(weak), lqr_check)
    assert update.refused is not None and update.refused.startswith("closed-loop check: ")
    assert update.learner.estimate is learner.estimate
    ok = lrn.learn(learner, noise_free(VESSEL.beta), lqr_check)
    assert ok.refused is None and ok.learner.estimate is not learner.estimate


def test_learner_state_pickles() -> None:
    rng = np.random.default_rng(10)
    prior = lrn.a_priori(VESSEL.beta, np.eye(10) * 1e-3, lrn.free_mask(["b3", "fU"]))
    learner = lrn.learn(lrn.start_mission(VESSEL, prior), random_batch(rng, VESSEL.beta, 9)).learner
    back = pickle.loads(pickle.dumps(learner))
    np.testing.assert_array_equal(back.estimate.cov, learner.estimate.cov)
    np.testing.assert_array_equal(back.mission.xx, learner.mission.xx)


def test_bad_inputs_are_rejected() -> None:
    with pytest.raises(ValueError, match="unknown parameter"):
        lrn.free_mask(["b4"])
    with pytest.raises(ValueError, match="not positive definite"):
        lrn.a_priori(VESSEL.beta, np.zeros((10, 10)), lrn.free_mask(["b3"]))
    with pytest.raises(ValueError, match="shape"):
        lrn.LearningData(np.zeros((3, 3)), np.zeros((2, 2)), np.zeros(3), np.zeros(3),
                       np.zeros((3, 3)), np.ones(3))


def _table41():
    path = Path(__file__).parents[2] / "benchmarks" / "learning_table41.py"
    spec = importlib.util.spec_from_file_location("learning_table41", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_table41_trends() -> None:
    """Table 4.1 with 300 trials instead of 1,000. Under a right prior alpha-hat of (4.118)
    has mean -1 (the final estimate is fitted to the same data) and spread of about 2, so
    the clipped mean sits near 1.5; the thresholds leave room for 300-trial noise (the
    clipped alpha's standard error is under 0.1 in the right/underconfident cells)."""
    table = _table41().mean_alpha(trials=300)  # the benchmark's Phi and beta
    right, under = table[1, 1], table[1, 2]
    assert 1.0 <= right < 2.0 and 1.0 <= under < 2.0
    assert table[1, 0] > 3.0 * right  # overconfident prior
    assert table[2, 1] > 5.0 * right  # true value moved, confidence right
    assert table[2, 0] > 100.0  # moved and overconfident
    assert np.all(table[:, 2] < 2.0)  # underconfidence forgives a moved value
