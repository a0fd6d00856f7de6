"""The true plant: its linearisation at rest, its thruster, and its noise intensity."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from algorithms.allocation import allocate, applied_force, slew_azimuth
from algorithms.model import ActuatorLimits, PlantTerms, load_vessel
from sim.plant import Plant, PlantState, derivatives

VESSEL = load_vessel()


@pytest.mark.parametrize("coriolis", [False, True])
def test_linearisation_at_rest_is_the_parameter_model(coriolis):
    vessel = replace(VESSEL, plant=replace(VESSEL.plant, coriolis=coriolis))
    eps = 1e-6
    J = np.zeros((3, 3))
    for i in range(3):
        dnu = np.zeros((1, 3))
        dnu[0, i] = eps
        plus, _ = derivatives(vessel, dnu, np.zeros((1, 3)), np.zeros((1, 2)))
        minus, _ = derivatives(vessel, -dnu, np.zeros((1, 3)), np.zeros((1, 2)))
        J[:, i] = (plus[0] - minus[0]) / (2 * eps)
    assert J == pytest.approx(VESSEL.a, abs=1e-6)


def test_quadratic_drag_slows_the_vessel_at_speed():
    nu = np.array([[0.15, 0.0, 0.0]])
    lin = replace(VESSEL, plant=PlantTerms())
    tau = np.array([[0.1312, 0.0]])
    with_drag, _ = derivatives(VESSEL, nu, np.zeros((1, 3)), tau)
    without, _ = derivatives(lin, nu, np.zeros((1, 3)), tau)
    assert with_drag[0, 0] == pytest.approx(without[0, 0] - VESSEL.plant.du2 * 0.15**2)
    assert VESSEL.plant.du2 * 0.15 == pytest.approx(0.05 * -VESSEL.a[0, 0], rel=0.02)  # +5%


def test_allocation_takes_the_realisation_nearest_the_current_azimuth():
    limits = ActuatorLimits()
    tau = np.array([[-0.1, 0.01]])
    thrust, target = allocate(tau, np.array([0.0]), limits)
    assert thrust[0] < 0 and abs(target[0]) < 0.2  # reverse thrust, not a half turn
    assert applied_force(thrust, target) == pytest.approx(tau)
    thrust, target = allocate(tau, np.array([3.0]), limits)
    assert thrust[0] > 0 and target[0] == pytest.approx(math.atan2(0.01, -0.1))


def test_servo_slews_at_its_rate_and_thrust_saturates():
    limits = ActuatorLimits(thrust_max=0.5)
    thrust, target = allocate(np.array([[0.0, 2.0]]), np.array([0.0]), limits)
    assert abs(thrust[0]) == pytest.approx(0.5)
    az = slew_azimuth(np.array([0.0]), target, 0.1, limits.azimuth_rate_rad_s)
    assert abs(az[0]) == pytest.approx(math.radians(9.5))


def test_velocity_variance_grows_at_the_noise_intensity():
    # Free drift from rest with the damping removed: var(nu(t)) = W_nu t exactly.
    beta = np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    vessel = replace(VESSEL.with_beta(beta), plant=PlantTerms())
    plant = Plant(vessel, np.random.default_rng(3), dt=0.02)
    state = PlantState.at(20000, np.zeros(3))
    for _ in range(100):
        plant.step(state, np.zeros((20000, 2)))
    var = state.nu.var(axis=0)
    # 20,000 samples: the variance estimate has relative sd sqrt(2/N) = 1%.
    assert var == pytest.approx(np.diag(VESSEL.W_nu) * 2.0, rel=0.05)
