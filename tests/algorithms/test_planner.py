"""Algorithm 8: admissible heuristic, waypoint geometry, incremental cost, no-plan errors."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from algorithms.collision import plan_collision_probability
from algorithms.heuristic import corner_waypoints
from algorithms.maneuvers import Maneuver, motion_group, relative
from algorithms.model import load_vessel
from algorithms.obstacles import Footprint, ObstacleMap
from algorithms.plan_io import format_plan, parse_plan
from algorithms.planner import NoPlanError, PlanningProblem, _Search, _sweep, plan
from algorithms.scenario import load_scenario

VESSEL = load_vessel()
BLOCK = Polygon([(1.5, -0.6), (2.5, -0.6), (2.5, 0.6), (1.5, 0.6)])


def _problem(**kw) -> PlanningProblem:
    args = dict(vessel=VESSEL, start=np.zeros(3), start_letter="e", goal=(4.0, 0.0),
                goal_tolerance=0.4, obstacles=(BLOCK,), U=0.15, R=math.radians(9.0),
                trim_duration=5.0)
    args.update(kw)
    return PlanningProblem(**args)


@pytest.fixture(scope="module")
def robust():
    return plan(_problem())


def test_the_plan_reaches_the_goal_clear_of_the_block(robust):
    end = robust.plan.end
    assert math.hypot(end[0] - 4.0, end[1]) <= 0.4
    assert robust.cost == pytest.approx(robust.duration / ((1 - robust.p_hit) * robust.p_goal))
    assert robust.p_goal > 0.99
    assert 0.0 <= robust.p_hit < 0.05
    poses = robust.plan.reference(np.linspace(0, robust.duration, 800))[1]
    assert not ObstacleMap((BLOCK,)).hull_hits(poses, Footprint()).any()


def test_heuristic_never_exceeds_the_cost_to_go_along_the_plan_found(robust):
    search = _Search(_problem(), False)
    ends = np.array([robust.plan.start] + [m.end for m in robust.plan.maneuvers])
    remaining = robust.duration - np.concatenate([[0.0], np.cumsum(
        [m.duration for m in robust.plan.maneuvers])])
    h = search.heuristic(ends[:, :2])
    assert np.all(h <= remaining + 1e-9)
    assert h[0] > 0.8 * robust.duration  # and it is informative


def test_nominal_path_follows_the_reference_and_rejects_a_hull_in_the_block():
    search = _Search(_problem(), False)
    trim = search.trims["a"]
    clear = Maneuver("a", trim.nu, trim.tau, 5.0, np.array([0.0, -2.0, 0.3]))
    path = search.nominal_path((clear,))
    taus = np.linspace(0.0, 5.0, len(path))
    assert path == pytest.approx(clear.reference(taus)[:, :2], abs=1e-12)
    # the same trim and duration from a pose whose hull ends in the block: rejected
    assert search.nominal_path((Maneuver("a", trim.nu, trim.tau, 5.0,
                                         np.array([0.8, 0.0, 0.0])),)) is None


def test_sweep_samples_hulls_as_motion_group_and_footprint_do_and_agrees_with_shapely():
    # the compiled sweep against the numpy sampling it replaces, to rounding, and its
    # verdicts against shapely, for random maneuvers around and through the block
    search = _Search(_problem(), False)
    fp, e = Footprint(), ObstacleMap((BLOCK,)).edges
    rng = np.random.default_rng(4)
    verdicts = set()
    for k in range(400):
        letter = "abcdfghiw"[k % 9]
        trim = search.trims["b" if letter == "w" else letter]
        start = np.array([rng.uniform(-0.5, 4.5), rng.uniform(-2.0, 2.0), rng.uniform(-4, 4)])
        duration = (5.0, float(rng.uniform(0.0, 12.0)), 0.0)[k % 3]
        n = max(2, math.ceil(duration / 0.25) + 1)
        delta = motion_group(trim.nu, np.linspace(0.0, duration, n))
        local = np.concatenate([delta[:, None, :2], fp.corners(delta)], axis=1)
        c, s = math.cos(start[2]), math.sin(start[2])
        want = np.stack([start[0] + c * local[..., 0] - s * local[..., 1],
                         start[1] + s * local[..., 0] + c * local[..., 1]], axis=-1)
        hits = shapely.intersects(shapely.polygons(want[:, 1:]), BLOCK)
        path = np.empty((n, 2))
        touching = _sweep(start, trim.nu, duration, search.hull_corners, e.edges, e.starts,
                          e.bbox, path)
        assert touching == hits.any()
        if not touching:
            np.testing.assert_allclose(path, want[:, 0], rtol=0, atol=1e-12)
        verdicts.add(touching)
        m = Maneuver(letter, trim.nu, trim.tau, duration, start)
        assert (search.nominal_path((m,)) is None) == hits.any()
    assert verdicts == {True, False}
    # a hull whose bow lies on the block's edge touches it
    b = search.trims["b"]
    graze = np.array([1.5 - 0.5 * fp.length, 0.0, 0.0])
    assert _sweep(graze, b.nu, 0.0, search.hull_corners, e.edges, e.starts, e.bbox,
                  np.empty((2, 2)))
    assert search.nominal_path((Maneuver("b", b.nu, b.tau, 0.0, graze),)) is None


def test_incremental_collision_probability_equals_the_whole_plan_evaluation(robust):
    search = _Search(_problem(), False)
    whole = plan_collision_probability(robust.plan, VESSEL, search.obstacles, Footprint(),
                                       dt_obs=search.dt_obs)
    assert whole == pytest.approx(robust.p_hit, rel=1e-9, abs=1e-15)


def test_waypoints_sit_off_the_corners_and_alignment_points_at_them():
    wps = corner_waypoints(ObstacleMap((BLOCK,)), 0.375, 0.25)
    assert sorted(map(tuple, np.round(wps, 9))) == sorted(
        [(1.125, -0.975), (1.125, 0.975), (2.875, -0.975), (2.875, 0.975)])
    search = _Search(_problem(), False)
    root = search_root(search)
    children, ends, _ = search.candidates(root)
    for child, end in zip(children, ends, strict=True):
        ms = search.maneuvers(root, child)
        assert end == pytest.approx(ms[-1].end, abs=1e-12)
        if ms[-1].letter != "w":
            continue
        leg = ms[-1]
        rel = relative(leg.start, np.array([*leg.waypoint, 0.0]))
        assert rel[1] == pytest.approx(0.0, abs=1e-9) and rel[0] > 0  # straight ahead
        assert leg.end[:2] == pytest.approx(leg.waypoint, abs=1e-9)


def search_root(search):
    from algorithms.planner import _Node

    p = search.problem
    return _Node(-1, (), p.start, search.trims["e"].nu, np.zeros(6), np.zeros((6, 6)),
                 0.0, 0.0, 0.0)


def test_the_result_round_trips_through_the_plan_string_and_pickle(robust):
    sc_plan = parse_plan(format_plan(robust.plan))
    assert sc_plan[0] == "e"
    again = pickle.loads(pickle.dumps(robust))
    assert format_plan(again.plan) == format_plan(robust.plan)
    err = pickle.loads(pickle.dumps(NoPlanError("unreachable", "no plan: x")))
    assert err.reason == "unreachable"


def test_time_only_is_no_slower_and_reports_its_risk(robust):
    fast = plan(_problem(), time_only=True)
    assert fast.duration <= robust.duration + 1e-9
    assert fast.cost == pytest.approx(fast.duration)
    assert 0.0 <= fast.p_hit <= 1.0


def test_narrow_passage_robust_plan_is_longer_and_safer():
    sc = load_scenario("scenarios/narrow_passage.toml")
    fast = plan(PlanningProblem.from_scenario(sc), time_only=True)
    assert fast.p_hit > 0.5  # straight through the gap
    safe = plan(PlanningProblem.from_scenario(sc))
    assert safe.duration > fast.duration and safe.p_hit < fast.p_hit / 10
    # the heuristic is a lower bound of the remaining cost along both plans (3.149)
    search = _Search(PlanningProblem.from_scenario(sc), False)
    for found in (fast, safe):
        ends = np.array([found.plan.start] + [m.end for m in found.plan.maneuvers])
        remaining = found.duration - np.concatenate(
            [[0.0], np.cumsum([m.duration for m in found.plan.maneuvers])])
        assert np.all(search.heuristic(ends[:, :2]) <= remaining + 1e-9)


@pytest.mark.parametrize("name", ["wall_backout", "islands_current", "narrow_passage",
                                  "channel_turn"])
def test_dominance_pruning_finds_the_plan_algorithm_8_finds(name):
    # Keeping only the cheapest node per cell is not in Algorithm 8: a costlier node may
    # carry less risk ahead. With every node kept the search finds the same plans (and
    # with cells 4x finer in position and heading, measured by hand, too).
    sc = load_scenario(f"scenarios/{name}.toml")
    pruned = plan(PlanningProblem.from_scenario(sc))
    full = plan(PlanningProblem.from_scenario(sc, dominance_pruning=False))
    assert format_plan(full.plan) == format_plan(pruned.plan)
    assert full.cost == pytest.approx(pruned.cost, rel=1e-12)
    assert full.iterations > pruned.iterations


@pytest.mark.parametrize(
    ("kw", "reason"),
    [
        (dict(start=np.array([2.0, 0.0, 0.0])), "start_in_obstacle"),
        (dict(goal=(2.0, 0.5)), "goal_in_obstacle"),
        (dict(obstacles=(BLOCK, Polygon([(3.5, -5), (3.7, -5), (3.7, 5), (3.5, 5)]),
                         Polygon([(3.5, 5), (5.0, 5), (5.0, 5.2), (3.5, 5.2)]),
                         Polygon([(3.5, -5.2), (5.0, -5.2), (5.0, -5), (3.5, -5)]),
                         Polygon([(5.0, -5.2), (5.2, -5.2), (5.2, 5.2), (5.0, 5.2)]))),
         "unreachable"),
        (dict(max_iterations=2), "budget_exhausted"),
    ],
)
def test_every_no_plan_case_is_one_clear_error(kw, reason):
    with pytest.raises(NoPlanError) as info:
        plan(_problem(**kw))
    assert info.value.reason == reason
    assert "\n" not in str(info.value) and str(info.value).startswith("no plan:")
