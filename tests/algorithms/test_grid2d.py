"""The 2D grid example (thesis 5.2): predictions, Algorithm 10, the flown truth, map files, CLI."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from algorithms.grid2d.flight import fly
from algorithms.grid2d.grid_map import GridMapError, grid_map_from_dict, load_grid_map
from algorithms.grid2d.practicing import (
    phit_with_practice,
    phit_without_practice,
    practiced_error_variance,
    practicing_pays,
)
from algorithms.grid2d.prediction import predict_plan
from algorithms.grid2d.search import distance_to_goal, plan_grid
from tools.cli import main

GRID = Path(__file__).resolve().parents[2] / "scenarios" / "grid"
WALL, HALLWAY, OPEN = (load_grid_map(GRID / f"{n}.toml") for n in ("wall", "hallway", "open"))


def test_figure_5_6_predictions_eeeen_and_seneeen():
    assert predict_plan(WALL, "EEEEN").final.phit == pytest.approx(0.421, abs=0.01)
    practiced = predict_plan(WALL, "SENEEEN")
    assert practiced.final.phit == pytest.approx(0.143, abs=0.01)
    # the practice step S is at risk too: 1.4 points of it ((5.25) alone gives 13.1%)
    assert practiced.step_hit[1] == pytest.approx(0.0139, abs=5e-4)
    assert practiced.step_hit[-1] == pytest.approx(0.131, abs=5e-4)


@pytest.mark.parametrize(("plan", "predicted"), [("EEEEN", 0.421), ("SENEEEN", 0.143)])
def test_monte_carlo_with_true_gains_about_the_estimate_agrees(plan, predicted):
    runs = 2000
    flights = fly(WALL, plan, runs, np.random.default_rng(5))
    # the claim is 3 points for 10,000 runs (benchmarks/grid_montecarlo.py); 2,000 runs add
    # their own binomial sampling error, 2.5 sd of it
    sd = math.sqrt(predicted * (1 - predicted) / runs)
    assert abs(flights.rate - predicted) < 0.03 + 2.5 * sd
    low, high = flights.interval()
    assert low < flights.rate < high


def test_figure_5_3_predicted_gain_variance_matches_the_learner():
    """(5.10)-(5.13) on the plan of Figure 5-2 against the flown estimates' mean squared error.
    The prediction is 5-8% low ((5.12) over-counts the learning); 4,000 runs measure a
    variance to about 2.2% (1 sd), so 15% leaves 3 sd."""
    grid = grid_map_from_dict({"start": [0, 0], "goal": [2, 4], "x_cells": [-1, 4],
                               "y_cells": [-1, 4], "gains": [1.0, -1.0],
                               "prior_variance": 0.1, "noise_variance": 0.01}, "fig5-3")
    predicted = predict_plan(grid, "EEENNNWSWN").gain_variance
    flights = fly(grid, "EEENNNWSWN", 4000, np.random.default_rng(3))
    measured = np.mean((flights.estimates - flights.true_gains[:, None, :]) ** 2, axis=0)
    assert predicted == pytest.approx(measured, rel=0.15)
    assert predicted[3, 1] == 0.1 and predicted[-1, 0] < 0.002  # no Y data before the first N


def test_least_squares_estimates_equal_a_direct_solve():
    """(5.8)-(5.9) as fly updates them, step by step, against lstsq of the data with the prior
    as one more observation of weight R0 = W / P0."""
    flights = fly(WALL, "SENEEEN", 5, np.random.default_rng(1))
    r0 = WALL.noise_variance / WALL.prior_variance
    for run in range(flights.runs):
        for k in range(1, len(flights.tau[run]) + 1):
            for ch in range(2):
                phi = flights.tau[run, :k, ch]
                if not np.any(phi):
                    assert flights.estimates[run, k, ch] == WALL.gains[ch]
                    continue
                A = np.concatenate([[math.sqrt(r0)], phi])[:, None]
                y = np.concatenate([[math.sqrt(r0) * WALL.gains[ch]], flights.y[run, :k, ch]])
                direct = np.linalg.lstsq(A, y, rcond=None)[0][0]
                assert flights.estimates[run, k, ch] == pytest.approx(direct, rel=1e-12)


def test_flying_with_the_true_gains_known_follows_the_plan_exactly():
    certain = WALL.with_learning(prior_variance=1e-300)
    flights = fly(certain, "SENEEEN", 3, np.random.default_rng(0))
    assert np.allclose(flights.positions[:, -1], WALL.goal, atol=1e-9)
    assert not flights.hit.any()


def test_practicing_closed_forms_match_the_recursion_for_any_gain():
    """(5.22) and (5.24) against the step-by-step prediction, here with b_y != 1."""
    for b in (0.5, -2.0):
        grid = replace(WALL, gains=(1.0, b)).with_learning(0.3, 0.02)
        assert predict_plan(grid, "EEEEN").step_hit[-1] == pytest.approx(
            phit_without_practice(0.3, b, 0.2), rel=1e-12)
        assert predict_plan(grid, "SENEEEN").error_variance[-1, 1] == pytest.approx(
            practiced_error_variance(0.3, 0.02, b), rel=1e-6)
    assert phit_with_practice(1.0, 0.1, 1.0, 0.2) == pytest.approx(0.131, abs=5e-4)


def test_the_planner_practices_on_the_wall_map():
    result = plan_grid(WALL)
    assert result.prediction.plan == "SENEEEN"
    assert result.prediction.final.cost < predict_plan(WALL, "EEEEN").final.cost
    assert result.iterations > 1 and result.seconds > 0


@pytest.mark.parametrize(("P0", "W", "practices"), [
    (1.0, 0.01, True), (5.0, 0.003, True),         # well inside the practicing region
    (0.01, 0.1, False), (0.3, 5.0, False),         # well inside the shortest-plan region
])
def test_condition_5_26_and_the_planner_agree_inside_each_region(P0, W, practices):
    assert practicing_pays(P0, W, 1.0, 0.2, 5, 2) == practices
    plan = plan_grid(WALL.with_learning(P0, W)).prediction.plan
    assert (len(plan) > 5) == practices


def test_condition_5_26_leaves_out_the_practice_steps_own_risk():
    """With P0 = 100 the S step itself is likely to hit the wall (sd 10 m): (5.26) practices,
    the planner, counting that step, does not."""
    assert practicing_pays(100.0, 0.01, 1.0, 0.2, 5, 2)
    result = plan_grid(WALL.with_learning(100.0, 0.01))
    assert len(result.prediction.plan) == 5
    assert predict_plan(WALL.with_learning(100.0, 0.01), "SENEEEN").step_hit[1] > 0.4


def test_hallway_practices_north_south_at_high_prior_variance_only():
    high = plan_grid(HALLWAY).prediction   # P0 = 2 I, W = 0.3
    entrance = high.plan.index("EEEE")     # the run east into the corridor
    assert high.final.steps == 11 and {"N", "S"} <= set(high.plan[:entrance])
    assert high.final.cost < predict_plan(HALLWAY, "EEEEEENNN").final.cost
    low = plan_grid(HALLWAY.with_learning(prior_variance=0.01)).prediction
    assert low.plan == "EEEEEENNN"


@pytest.mark.parametrize(("P0", "W"), [(2.0, 0.3), (1.0, 0.1), (10.0, 0.3)])
def test_on_the_open_map_practicing_does_not_pay(P0, W):
    grid = OPEN.with_learning(P0, W)
    assert plan_grid(grid).prediction.final.steps == distance_to_goal(grid)[grid.start]


@pytest.mark.parametrize(("grid", "P0", "W"), [
    (WALL, 1.0, 0.1), (WALL, 10.0, 0.1), (WALL, 0.1, 0.001), (HALLWAY, 1.0, 0.1),
    (HALLWAY, 0.01, 0.3)])
def test_dominance_pruning_keeps_the_optimal_cost(grid, P0, W):
    g = grid.with_learning(P0, W)
    pruned, plain = plan_grid(g), plan_grid(g, prune=False)
    assert pruned.prediction.final.cost == pytest.approx(plain.prediction.final.cost, rel=1e-12)
    assert pruned.iterations <= plain.iterations


def test_search_limits_and_unreachable_goals_are_one_clear_error():
    with pytest.raises(GridMapError, match="search stopped after 5 iterations"):
        plan_grid(HALLWAY, max_iterations=5)
    walled = replace(WALL, walls=np.vstack([WALL.walls, [[2.5, 3.5, -4.0, 1.5]]]))
    with pytest.raises(GridMapError, match="no nominally free path"):
        plan_grid(walled)
    with pytest.raises(GridMapError, match=r"step 6 \(N\) enters a wall"):
        predict_plan(WALL, "EEEENN")
    with pytest.raises(GridMapError, match=r"letter 2 \('X'\) is not N, S, E or W"):
        predict_plan(WALL, "EX")


MAP = {"start": [0, 0], "goal": [2, 0], "x_cells": [0, 2], "y_cells": [0, 0],
       "prior_variance": 1.0, "noise_variance": 0.1, "gains": [1.0, 1.0],
       "walls": [{"x": [-1.0, 3.0], "y": [0.5, 1.0]}]}


@pytest.mark.parametrize(("change", "message"), [
    ({"noise_varaince": 0.1}, r"m.toml: unknown key 'noise_varaince' \(did you mean "
                              r"noise_variance\?\)"),
    ({"walls": [{"x": [0.0, 1.0], "yy": [1.0, 2.0]}]},
     r"m.toml: wall 0: unknown key 'yy' \(did you mean y\?\)"),
    ({"prior_variance": None}, r"m.toml: missing key 'prior_variance'"),
    ({"prior_variance": -1.0}, r"m.toml: 'prior_variance' must be a positive number, got -1.0"),
    ({"start": [0.5, 0]}, r"m.toml: 'start' must be 2 integers"),
    ({"goal": [5, 0]}, r"m.toml: 'goal' \[5, 0\] is outside x_cells/y_cells"),
    ({"gains": [0.0, 1.0]}, r"m.toml: 'gains' must be nonzero"),
    ({"walls": [{"x": [1.0, 0.0], "y": [1.0, 2.0]}]}, r"m.toml: wall 0: 'x' and 'y' must"),
    ({"walls": [{"x": [1.5, 2.5], "y": [-1.0, 1.0]}]}, r"m.toml: 'goal' \[2, 0\]: the robot"),
    ({"x_cells": [2, 0]}, r"m.toml: 'x_cells' must be \[lowest, highest\]"),
])
def test_bad_map_data_is_one_line_naming_the_file_and_key(change, message):
    data = {**MAP, **change}
    data = {k: v for k, v in data.items() if v is not None}
    with pytest.raises(GridMapError, match=message) as err:
        grid_map_from_dict(data, "m.toml")
    assert "\n" not in str(err.value)


def test_bad_map_files_through_the_cli(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('start = [0, 0\n')
    assert main(["grid", str(bad)]) == 2
    assert "bad.toml: not valid TOML" in capsys.readouterr().err
    assert main(["grid", str(tmp_path / "missing.toml")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot read grid map file" in err
    assert main(["grid", str(GRID / "wall.toml"), "--p0", "-1"]) == 2
    assert "--p0 must be a positive number" in capsys.readouterr().err
    blocked = tmp_path / "file"
    blocked.write_text("")
    assert main(["grid", str(GRID / "wall.toml"), "--png", str(blocked / "map.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"cannot write {blocked / 'map.png'}" in err


def test_cli_plans_flies_and_writes_png_and_json(tmp_path, capsys):
    png, out = tmp_path / "wall.png", tmp_path / "wall.json"
    assert main(["grid", str(GRID / "wall.toml"), "--mc", "300", "--png", str(png),
                 "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "plan SENEEEN: T = 7 steps (shortest free path 5, 2 more to practice)" in text
    assert "predicted Phit = 14.3%" in text and "iterations in" in text
    assert "of 300 runs hit a wall" in text
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    data = json.loads(out.read_text())
    assert data["plan"] == "SENEEEN" and data["steps"] == 7
    assert data["phit"] == pytest.approx(0.143, abs=5e-4)
    assert data["monte_carlo"]["runs"] == 300 and len(data["prediction"]["step_hit"]) == 8
    assert main(["grid", str(GRID / "wall.toml"), "--plan", "EEEEN", "--w", "0.1"]) == 0
    assert "predicted Phit = 42.1%" in capsys.readouterr().out
