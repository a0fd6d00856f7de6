"""Trims, motion groups, waypoint alignment and plan strings (thesis 3.3-3.4)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from algorithms.approaches import approaches
from algorithms.maneuvers import (
    PlanError,
    PlanItem,
    align_time,
    build_plan,
    compose,
    motion_group,
    relative,
    trim_library,
)
from algorithms.model import load_vessel, rotation
from algorithms.plan_io import format_plan, items_from_json, parse_plan, plan_to_json

U, R = 0.15, math.radians(9.0)


@pytest.fixture(scope="module")
def trims():
    return trim_library(load_vessel(), U, R)


def test_trim_sideslip_and_inputs_match_the_index_values(trims):
    # Values computed independently from the Appendix A model (INDEX.md, "Trims").
    a, b, c, d = trims["a"], trims["b"], trims["c"], trims["d"]
    assert a.nu[1] == pytest.approx(0.0017, abs=5e-5)
    assert a.tau == pytest.approx([0.1312, -0.3097], abs=5e-4)
    assert b.nu[1] == pytest.approx(0.0, abs=1e-12)
    assert b.tau == pytest.approx([0.1312, 0.0], abs=5e-4)
    assert c.nu[1] == pytest.approx(-a.nu[1]) and c.tau[1] == pytest.approx(-a.tau[1])
    assert d.nu[1] == pytest.approx(0.0017, abs=5e-5)
    assert d.tau == pytest.approx([0.0, -0.3097], abs=5e-4)
    assert U / R == pytest.approx(0.955, abs=1e-3)


def test_every_trim_is_an_equilibrium_of_the_model(trims):
    model = load_vessel()
    for trim in trims.values():
        assert model.a @ trim.nu + model.b @ trim.tau == pytest.approx(np.zeros(3), abs=1e-12)


def _integrate(nu_seq, durations, pose0):
    """eta_dot = J(psi) nu integrated directly, maneuver after maneuver."""
    pose = np.asarray(pose0, dtype=float)
    for nu, T in zip(nu_seq, durations, strict=True):
        sol = solve_ivp(lambda _t, eta, nu=nu: rotation(eta[2]) @ nu, (0, T), pose,
                        rtol=1e-11, atol=1e-12)
        pose = sol.y[:, -1]
    return pose


def test_concatenated_motion_groups_equal_direct_integration(trims):
    letters, durations = "acbdfhi", [5.0, 3.0, 4.0, 2.5, 6.0, 5.0, 1.5]
    pose0 = np.array([1.0, -2.0, 0.3])
    pose = pose0
    for letter, T in zip(letters, durations, strict=True):
        pose = compose(pose, motion_group(trims[letter].nu, T))
    direct = _integrate([trims[x].nu for x in letters], durations, pose0)
    assert pose == pytest.approx(direct, abs=1e-8)


def test_relative_inverts_compose():
    pose0 = np.array([0.4, 1.2, -2.0])
    delta = np.array([1.5, -0.7, 0.9])
    assert relative(pose0, compose(pose0, delta)) == pytest.approx(delta)


@pytest.mark.parametrize("letter", ["a", "c", "d", "f"])
@pytest.mark.parametrize("waypoint", [(3.0, 2.0), (-2.0, 1.0), (0.5, -4.0), (4.0, 0.5)])
def test_alignment_time_is_the_first_root_of_the_bearing_error(trims, letter, waypoint):
    nu = trims[letter].nu
    pose0 = np.array([0.0, 0.0, 0.0])
    wp = np.array(waypoint)

    def bearing_error(t):
        p = compose(pose0, motion_group(nu, t))
        bearing = math.atan2(wp[1] - p[1], wp[0] - p[0])
        return (bearing - p[2] + math.pi) % (2 * math.pi) - math.pi

    t = align_time(pose0, nu, wp)
    if t is None:
        pytest.skip("waypoint inside this turn's circle")
    # Numerical truth: scan the error for sign changes where it passes through zero
    # (not the +-pi wrap), take the first, refine with brentq.
    grid = np.linspace(1e-6, 2 * math.pi / abs(nu[2]), 4000)
    err = np.array([bearing_error(x) for x in grid])
    roots = [brentq(bearing_error, grid[i], grid[i + 1])
             for i in range(len(grid) - 1)
             if err[i] * err[i + 1] < 0 and abs(err[i] - err[i + 1]) < 1.0]
    assert t == pytest.approx(roots[0], abs=1e-6)
    end = compose(pose0, motion_group(nu, t))
    ahead = relative(end, np.array([wp[0], wp[1], end[2]]))
    assert ahead[0] > 0 and abs(ahead[1]) < 1e-9


def test_waypoint_inside_turning_circle_falls_back_to_turn_in_place(trims):
    wp = (0.0, 0.9)  # inside trim a's circle of radius 0.955 centred at (0, 0.955)
    assert align_time(np.zeros(3), trims["a"].nu, np.array(wp)) is None
    plan = build_plan([PlanItem("a"), PlanItem("w", waypoint=wp)], np.zeros(3), trims,
                      trim_duration=5.0)
    assert [m.letter for m in plan.maneuvers] == ["d", "w"]
    assert plan.end[:2] == pytest.approx(wp, abs=1e-9)


def test_auto_alignment_chooses_the_quicker_forward_turn(trims):
    plan = build_plan([PlanItem("w", waypoint=(2.0, -3.0))], np.zeros(3), trims,
                      trim_duration=5.0)
    assert [m.letter for m in plan.maneuvers] == ["c", "w"]
    assert plan.maneuvers[0].align
    assert plan.end[:2] == pytest.approx([2.0, -3.0], abs=1e-9)


def test_approaches_equal_build_plan_for_every_waypoint(trims):
    # the planner's waypoint children (approaches, compiled) against one build_plan per
    # waypoint, to rounding (the compiled and numpy trigonometry may differ in the last
    # bit on some CPUs), from random poses, with waypoints far, near, on the pose,
    # behind and straight ahead
    rng = np.random.default_rng(7)
    seen = set()
    for k in range(300):
        pose = np.array([*rng.uniform(-5, 5, 2), rng.uniform(-8, 8)])
        ahead = np.array([math.cos(pose[2]), math.sin(pose[2])])
        wps = np.concatenate([rng.uniform(-6, 6, (6, 2)), pose[:2] + rng.normal(0, 1e-3, (1, 2)),
                              [pose[:2], pose[:2] - 2 * ahead, pose[:2] + (k % 4) * ahead]])
        for wp, got in zip(wps, approaches(pose, wps, trims), strict=True):
            try:
                want = build_plan([PlanItem("w", waypoint=(wp[0], wp[1]))], pose, trims,
                                  trim_duration=5.0).maneuvers
            except PlanError:
                assert got is None
                seen.add(None)
                continue
            ms = got.maneuvers(pose, trims)
            assert [m.letter for m in ms] == [m.letter for m in want]
            seen.add(ms[0].letter)
            for m, w in zip(ms, want, strict=True):
                assert m.duration == pytest.approx(w.duration, rel=1e-12, abs=1e-12)
                np.testing.assert_allclose(m.start, w.start, rtol=0, atol=1e-12)
                assert (m.align, m.waypoint) == (w.align, w.waypoint)
            if ms[0].align:
                assert ms[0].duration == pytest.approx(
                    align_time(pose, trims[ms[0].letter].nu, wp), rel=1e-12, abs=1e-12)
            np.testing.assert_allclose(got.end, want[-1].end, rtol=0, atol=1e-12)
    assert seen >= {None, "a", "c", "w"}


def test_plan_is_continuous_in_position_and_heading(trims):
    start, items = parse_plan("eccbaw")
    plan = build_plan(items, np.zeros(3), trims, trim_duration=5.0, goal=(4.5, -1.0),
                      start_letter=start)
    for prev, nxt in zip(plan.maneuvers, plan.maneuvers[1:], strict=False):
        assert prev.end == pytest.approx(nxt.start, abs=1e-12)
    assert plan.letters() == "eccbaw"
    assert plan.end[:2] == pytest.approx([4.5, -1.0], abs=1e-9)


def test_plan_string_round_trips_through_format_and_json(trims):
    start, items = parse_plan("eb7.5 c w(3,-2) h2 w")
    plan = build_plan(items, np.zeros(3), trims, trim_duration=5.0, goal=(0.0, -4.0),
                      start_letter=start)
    again = build_plan(parse_plan(format_plan(plan))[1], np.zeros(3), trims,
                       trim_duration=5.0, start_letter="e")
    letter, json_items, json_start = items_from_json(plan_to_json(plan))
    from_json = build_plan(json_items, json_start, trims, trim_duration=5.0, start_letter=letter)
    for other in (again, from_json):
        assert [m.letter for m in other.maneuvers] == [m.letter for m in plan.maneuvers]
        assert other.end == pytest.approx(plan.end, abs=1e-9)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty"),
        ("ebq", "does not parse at .q"),
        ("e", "no maneuvers"),
        ("w", "start-speed letter"),
        ("b0", "must be positive"),
        ("ebw(1,", "does not parse"),
    ],
)
def test_bad_plan_strings_fail_with_one_clear_line(text, message):
    with pytest.raises(PlanError, match=message) as info:
        parse_plan(text)
    assert "\n" not in str(info.value)


def test_waypoint_behind_after_a_fixed_trim_is_an_error(trims):
    with pytest.raises(PlanError, match="bare 'w'"):
        build_plan([PlanItem("w")], np.zeros(3), trims, trim_duration=5.0)
    with pytest.raises(PlanError, match="must be a turn"):
        build_plan([PlanItem("b"), PlanItem("w", waypoint=(1.0, 1.0))], np.zeros(3), trims,
                   trim_duration=5.0)
