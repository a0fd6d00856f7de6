"""``make test-fast`` is ``pytest -m "not slow"``: the tests that run in seconds, for the edit
loop. Besides the long statistical checks that mark themselves, everything in the modules
below is slow: they run the whole daemon (SITL, its process, its links end to end), a real
ground-station client, or the CLI's Monte Carlo; so are the tests named below, each a
Monte Carlo or a planner search of several seconds. ``make test`` runs all of them."""

from __future__ import annotations

import pytest

SLOW_MODULES = (
    "tests/e2e/",
    "tests/daemon/test_control_state.py",
    "tests/daemon/test_daemon_process.py",
    "tests/daemon/test_estimation_reset.py",
    "tests/daemon/test_foxglove_live.py",
    "tests/daemon/test_ground_commands.py",
    "tests/daemon/test_mavlink_ardupilot.py",
    "tests/daemon/test_mavlink_link.py",
    "tests/daemon/test_mavlink_signing.py",
    "tests/daemon/test_mission_intake.py",
    "tests/daemon/test_missing_devices.py",
    "tests/daemon/test_modes_failsafes.py",
    "tests/daemon/test_planner_warm_up.py",
    "tests/daemon/test_recorder.py",
    "tests/daemon/test_stale_start.py",
    "tests/daemon/test_zenoh_link.py",
    "tests/sim/test_collision_vs_montecarlo.py",
    "tests/sim/test_learning_sitl.py",
    "tests/sim/test_prediction_vs_montecarlo.py",
    "tests/sim/test_sitl_truth.py",
    "tests/tools/",
    "tests/algorithms/test_estimator.py::test_errors_agree_with_predicted_covariance",
    "tests/algorithms/test_estimator.py::test_outliers_are_rejected",
    "tests/algorithms/test_execution.py::test_pacing_keeps_a_saturated_vessel_nearer_its_path",
    "tests/daemon/test_model_store.py::test_kill_9_never_leaves_a_broken_file",
    "tests/algorithms/test_collision.py::test_the_wall_absorbs_n0_at_once_then_decays",
    "tests/algorithms/test_convergence.py::test_predict_and_mc_with_learn_write_the_convergence",
    "tests/algorithms/test_saturation.py::test_expected_time_over_the_limit_matches_the_monte",
    "tests/algorithms/test_saturation.py::test_the_planner_and_the_daemon_say_when_a_plan_needs",
    "tests/algorithms/test_planner_goal.py::test_the_chosen_plan_ends_at_the_goal",
    "tests/algorithms/test_hull_geometry.py::test_random_hull_poses_agree_with_shapely",
    "tests/algorithms/test_planner.py::test_dominance_pruning_finds_the_plan_algorithm_8_finds",
)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.nodeid.startswith(SLOW_MODULES):
            item.add_marker(pytest.mark.slow)
