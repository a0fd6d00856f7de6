"""Algorithm 7's gates conditioned on the previous gate and linearised at their design
points (issue 16): the bivariate normal, the gate sequence against a Monte Carlo of the
linear error model, the memory a leg hands to the next, and the curved hull constraint."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.linalg import solve_discrete_lyapunov
from scipy.special import ndtr
from scipy.stats import multivariate_normal, norm
from shapely.geometry import Polygon
from trim_dynamics import trim_dynamics

from algorithms.collision import leg_with_gates
from algorithms.error_stats import CROSS, HEADING
from algorithms.gate_kernel import NO_MEMORY, bvn_upper, design_point_row, gate, step_memory
from algorithms.maneuvers import Maneuver
from algorithms.obstacles import Footprint, ObstacleMap

LIMITS = [-3.0, -1.2, 0.0, 0.7, 2.5]
CORRELATIONS = [-0.9999, -0.99, -0.93, -0.6, -0.2, 0.0, 0.25, 0.5, 0.8, 0.92, 0.95, 0.99,
                0.9999]


@pytest.mark.parametrize("r", CORRELATIONS)
def test_the_bivariate_normal_matches_scipy(r):
    cdf = multivariate_normal(np.zeros(2), [[1.0, r], [r, 1.0]], abseps=1e-11,
                              releps=1e-11, maxpts=1_000_000).cdf
    for a in LIMITS:
        for b in LIMITS:
            ref = cdf([a, b])
            assert bvn_upper(-a, -b, r) == pytest.approx(ref, abs=1e-7), (a, b)


def test_the_bivariate_normal_at_perfect_correlation():
    # Y = X: P(X > max(h, k)); Y = -X: P(h < X < -k)
    assert bvn_upper(0.3, -0.5, 1.0) == pytest.approx(ndtr(-0.3), abs=1e-15)
    assert bvn_upper(-0.3, -0.5, -1.0) == pytest.approx(ndtr(0.5) - ndtr(-0.3), abs=1e-15)
    assert bvn_upper(0.6, 0.5, -1.0) == 0.0


def _wall_gates(condition: bool, d: float, gates: int, every: int
                ) -> tuple[float, np.ndarray, np.ndarray]:
    """Phit of a row of gates past a wall d off the hull's side on trim b's linear error
    model, from its stationary distribution: a gate every ``every`` 0.5 s steps, each with
    the outputs of the wall's two hull corners (cross-track plus the bow's or the stern's
    swing with the heading error). Returns (Phit, Phi, Qd)."""
    _, dyn = trim_dynamics("b")
    _, Phi, Qd = dyn.cached_step(0.5)
    cov = solve_discrete_lyapunov(Phi, Qd)
    h = np.zeros((2, 6))
    h[:, CROSS] = 1.0
    h[:, HEADING] = [0.625, -0.625]
    limits = np.full(2, d)
    mean = np.zeros(6)
    memory = NO_MEMORY
    m_mean, m_cov, m_lim = memory[:, 6].copy(), memory[:, :6].copy(), memory[6:, 7].copy()
    log_clear = 0.0
    for _ in range(gates):
        lc, m_mean, m_cov, m_lim = gate(mean, cov, m_mean, m_cov, m_lim, h, limits, 2,
                                        condition)
        log_clear += lc
        for _ in range(every):
            mean, cov = Phi @ mean, Phi @ cov @ Phi.T + Qd
            m_mean[:6] = Phi @ m_mean[:6]
            m_cov = step_memory(m_cov, Phi, Qd)
    return -np.expm1(log_clear), Phi, Qd


def test_conditioned_gates_match_a_monte_carlo_of_the_linear_error_model_on_a_wall():
    # The events are exactly the gates' own: a run hits at a gate when an output crosses
    # its limit there. 100,000 runs of e_k+1 = Phi e_k + w_k sampled at the gates, every
    # 3 s as the planner's (3.142) spaces them on trim b. Each conditioned on the previous
    # gate only, the prediction is 1.03-1.07x this from 36% to 1.5% (1.01-1.08x with gates
    # every 0.5-2 s), the thesis's unconditioned gates 1.1-1.4x (1.3-3.9x).
    d, gates, every = 0.4, 15, 6
    predicted, Phi, Qd = _wall_gates(True, d, gates, every)
    unconditioned = _wall_gates(False, d, gates, every)[0]
    rng = np.random.default_rng(16)
    runs = 100_000
    e = rng.multivariate_normal(np.zeros(6), solve_discrete_lyapunov(Phi, Qd), runs)
    L = np.linalg.cholesky(Qd + 1e-18 * np.eye(6))
    hit = np.zeros(runs, dtype=bool)
    for _ in range(gates):
        y = e[:, CROSS] + 0.625 * np.abs(e[:, HEADING])
        hit |= y >= d
        for _ in range(every):
            e = e @ Phi.T + rng.standard_normal((runs, 6)) @ L.T
    measured = hit.mean()
    assert 0.03 < measured < 0.15
    assert predicted / measured == pytest.approx(1.0, abs=0.08)
    assert unconditioned / measured > 1.25  # what the conditioning removes


def test_a_leg_hands_its_gate_memory_to_the_next():
    # Trim b for 20 s past a wall: in one leg, or in two of 10 s whose second starts from
    # the first's end state and gate memory, the same Phit; without the memory, another.
    trim, dyn = trim_dynamics("b")
    wall = ObstacleMap((Polygon([(-1, -0.3), (5, -0.3), (5, -1.3), (-1, -1.3)]),))
    cov = solve_discrete_lyapunov(*dyn.cached_step(0.5)[1:])
    kw = dict(dt_obs=2.0, obstacles=wall, footprint=Footprint(), f_global=np.zeros(2))
    # lettered as a trim that ends on time: the two legs join with no termination between
    whole = Maneuver("h", trim.nu, trim.tau, 20.0, np.zeros(3))
    _, lc_whole, _ = leg_with_gates(whole, dyn, trim.nu, np.zeros(6), cov, start_time=0.0,
                                    **kw)
    first = Maneuver("h", trim.nu, trim.tau, 10.0, np.zeros(3))
    second = Maneuver("h", trim.nu, trim.tau, 10.0, first.end)
    leg, lc1, memory = leg_with_gates(first, dyn, trim.nu, np.zeros(6), cov, start_time=0.0,
                                      **kw)
    _, lc2, _ = leg_with_gates(second, dyn, trim.nu, leg.end_mean, leg.end_cov,
                               start_time=10.0, memory=memory, **kw)
    _, lc2_cold, _ = leg_with_gates(second, dyn, trim.nu, leg.end_mean, leg.end_cov,
                                    start_time=10.0, **kw)
    assert -1.0 < lc_whole < -0.01
    assert lc1 + lc2 == pytest.approx(lc_whole, rel=1e-9)
    assert abs(lc1 + lc2_cold - lc_whole) > 0.01


@pytest.mark.parametrize("d", [0.2, 0.3, 0.4])
def test_the_design_point_row_gives_the_hull_corners_exact_reach(d):
    # The starboard stern corner (arm (-0.625, -0.125)) toward a wall on the starboard
    # side, trim b's stationary error: P(z + A sin psi + bend (cos psi - 1) >= d) by
    # integrating over psi, against the normal tail of the row at the design point.
    _, dyn = trim_dynamics("b")
    cov = solve_discrete_lyapunov(*dyn.cached_step(0.5)[1:])
    h = np.zeros(6)
    h[CROSS], h[HEADING] = -1.0, 0.625
    bend = 0.125
    Vz, c, Vpsi = cov[CROSS, CROSS], -cov[CROSS, HEADING], cov[HEADING, HEADING]

    def density(psi):
        z_mean, z_var = c / Vpsi * psi, Vz - c * c / Vpsi
        reach = d - 0.625 * np.sin(psi) - bend * (np.cos(psi) - 1.0)
        return norm.pdf(psi, scale=np.sqrt(Vpsi)) * norm.sf(reach, z_mean, np.sqrt(z_var))

    exact = quad(density, -np.pi, np.pi, points=[0.0])[0]
    slope, dist = design_point_row(h, bend, d, cov)
    row = h.copy()
    row[HEADING] = slope
    at_design_point = norm.sf(dist / np.sqrt(row @ cov @ row))
    at_mean = norm.sf(d / np.sqrt(h @ cov @ h))
    assert 0.005 < exact < 0.3
    assert at_design_point / exact == pytest.approx(1.0, abs=0.01)
    assert at_mean / exact > 1.02  # 1.03x at 12%, 1.11x at 3.5%, 1.31x at 0.7%
