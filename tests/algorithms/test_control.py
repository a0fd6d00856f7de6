"""The LQR per maneuver, its input weight within the thrust limit, and the shared control
law (thesis 3.5)."""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace
from pathlib import Path

import control
import numpy as np
import pytest

from algorithms.control import (
    b_inv,
    control_law,
    design_controller,
    reference_local_error,
    reference_local_system,
    stationary_exceedance,
)
from algorithms.error_stats import plan_controllers, predict
from algorithms.maneuvers import trim_library
from algorithms.model import load_vessel
from algorithms.plan_io import parse_plan
from algorithms.scenario import load_scenario
from sim.montecarlo import run_plan

MODEL = load_vessel()
TRIMS = trim_library(MODEL, 0.15, math.radians(9.0))


@pytest.mark.parametrize("letter", list("abc"))
def test_position_feedback_gain_equals_python_control_lqr(letter):
    nu_r = TRIMS[letter].nu
    ctrl = design_controller(MODEL, nu_r, position_feedback=True)
    A, B = reference_local_system(MODEL, nu_r)
    K, _, _ = control.lqr(A, B, np.diag(MODEL.control.q_position), np.diag(MODEL.control.r))
    assert ctrl.K == pytest.approx(np.asarray(K), rel=1e-8, abs=1e-10)


@pytest.mark.parametrize("letter", list("defghi"))
def test_velocity_only_gain_equals_lqr_on_velocity_subsystem(letter):
    ctrl = design_controller(MODEL, TRIMS[letter].nu, position_feedback=False)
    K, _, _ = control.lqr(MODEL.a, MODEL.b, np.diag(MODEL.control.q_velocity),
                          np.diag(MODEL.control.r))
    assert ctrl.K[:, :3] == pytest.approx(np.asarray(K), rel=1e-8)
    assert np.all(ctrl.K[:, 3:] == 0.0)


def test_kinematic_coupling_makes_cross_track_error_controlled():
    # INDEX.md: designed on the psi = 0 system the slowest pole of trim b is near -0.003;
    # on the reference-local linearisation it is near -0.074.
    ctrl = design_controller(MODEL, TRIMS["b"].nu, position_feedback=True)
    A, B = reference_local_system(MODEL, TRIMS["b"].nu)
    slowest = np.max(np.linalg.eigvals(A - B @ ctrl.K).real)
    assert slowest == pytest.approx(-0.074, abs=0.002)


@pytest.mark.parametrize("letter", list("abcdefghi"))
def test_feedforward_holds_every_trim(letter):
    trim = TRIMS[letter]
    ctrl = design_controller(MODEL, trim.nu, position_feedback=letter in "abc")
    assert b_inv(MODEL).shape == (2, 3)
    tau = control_law(ctrl, trim.nu, np.zeros(3), np.zeros(3))
    assert tau == pytest.approx(trim.tau, abs=1e-9)


def test_control_law_pushes_errors_back_toward_the_reference():
    ctrl = design_controller(MODEL, TRIMS["b"].nu, position_feedback=True)
    ref = np.array([1.0, 2.0, 0.5])
    c, s = math.cos(0.5), math.sin(0.5)
    behind = ref - 0.1 * np.array([c, s, 0.0])
    tau = control_law(ctrl, TRIMS["b"].nu, behind, ref)
    assert tau[0] > TRIMS["b"].tau[0]  # behind the reference: more forward thrust
    # To port of the track (positive cross-track): the closed loop must turn the bow to
    # starboard, i.e. yaw acceleration b3 * tau_y < 0.
    to_port = ref + 0.1 * np.array([-s, c, 0.0])
    tau = control_law(ctrl, TRIMS["b"].nu, to_port, ref)
    assert MODEL.b[2, 1] * tau[1] < 0


def test_reference_local_error_wraps_heading_and_rotates_position():
    e0 = reference_local_error(np.zeros(3), np.array([0.0, 1.0, math.pi - 0.1]),
                               np.zeros(3), np.array([0.0, 0.0, -math.pi + 0.1]))
    assert e0[5] == pytest.approx(-0.2)
    # The reference points along -X (rotated 0.1 rad): +Y in the world is to its starboard
    # and slightly behind.
    assert e0[3:5] == pytest.approx([-math.sin(0.1), -math.cos(0.1)])


def test_exceedance_rule_holds_a_noisy_trim_at_its_target():
    # At three times the icebreaker's noise the thesis's r would put trim b's stationary
    # command above the thrust limit far more than the file's 5%; the rule scales r until
    # it is 5%. Measured: the limited, paced vessel's commands after 30 s of a 60 s trim
    # (200 runs): 5.9% above the limit (5.4% on an ideal actuator that only counts them);
    # the tolerance is about three times the Monte Carlo's spread over seeds.
    base = load_scenario("scenarios/eccbaw.toml")
    vessel = base.vessel.with_noise_scale(3.0)
    nu_r = TRIMS["b"].nu
    ctrl = design_controller(vessel, nu_r, position_feedback=True)
    assert ctrl.input_scale > 2.0
    assert stationary_exceedance(vessel, nu_r, ctrl.K, True) == pytest.approx(0.05, abs=2e-3)
    thesis = design_controller(replace(vessel, control=replace(vessel.control, exceedance=1.0)),
                               nu_r, position_feedback=True)
    assert thesis.input_scale == 1.0
    assert stationary_exceedance(vessel, nu_r, thesis.K, True) > 0.15
    p = base.plan(*parse_plan("bb60"))
    ctrls = plan_controllers(vessel, p)
    pred = predict(p, vessel, controllers=ctrls, dt=1.0)
    mc = run_plan(p, ctrls, vessel, runs=200, samples=(pred.maneuver, pred.tau), seed=5)
    tau = ctrl.tau_ff - mc.e0[:, pred.t > 30.0] @ ctrl.K.T
    assert 0.035 < np.nanmean(np.hypot(tau[..., 0], tau[..., 1]) > 1.0) < 0.08


def test_the_thesis_gains_stand_where_they_fit_the_limit():
    # The icebreaker at its own noise: 2.3% on a, b, c, so r is not scaled (A.5-A.7 hold)
    for letter, trim in TRIMS.items():
        ctrl = design_controller(MODEL, trim.nu, position_feedback=letter in "abc")
        assert ctrl.input_scale == 1.0
        assert stationary_exceedance(MODEL, trim.nu, ctrl.K, letter in "abc") < 0.05
    ideal = replace(MODEL.with_noise_scale(5.0), limits=replace(MODEL.limits, thrust_max=np.inf))
    assert design_controller(ideal, TRIMS["b"].nu, position_feedback=True).input_scale == 1.0


@pytest.mark.parametrize("path", sorted(Path("algorithms/vessels").glob("*.toml"))
                         + sorted(Path("scenarios/vessels").glob("*.toml")))
def test_vessel_files_state_and_explain_their_exceedance_target(path):
    text = path.read_text()
    control = text[text.index("[control]"):]
    assert tomllib.loads(control)["control"]["exceedance"] == load_vessel(path).control.exceedance
    comment = control[:control.index("exceedance =")]
    assert "scaled_gain" in comment and "thrust_max" in comment and "noise_scale" in comment
