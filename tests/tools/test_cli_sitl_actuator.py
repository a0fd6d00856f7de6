"""`usv sitl` refuses, with one line naming the scenario and before anything starts or is
deleted, what it cannot fly: the ideal actuator, a goal inside an obstacle."""

from __future__ import annotations

from pathlib import Path

from tools.cli import main

ROOT = Path(__file__).resolve().parents[2]


def test_sitl_refuses_a_scenario_on_the_ideal_actuator(tmp_path, capsys):
    path = tmp_path / "ideal.toml"
    path.write_text('actuator = "ideal"\n' + (ROOT / "scenarios" / "eccbaw.toml").read_text())
    model = tmp_path / "out" / "state" / "learned_model.json"
    model.parent.mkdir(parents=True)
    model.write_text("{}")
    assert main(["sitl", str(path), "--out", str(tmp_path / "out"), "--fresh"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("usv sitl: error:")
    assert 'actuator "ideal" cannot be flown in SITL' in err and str(path) in err
    assert model.exists()  # --fresh did not delete the learned model of a refused run


def test_sitl_refuses_a_goal_inside_an_obstacle_naming_the_scenario(tmp_path, capsys):
    path = tmp_path / "goal_in_block.toml"
    path.write_text('name = "goal_in_block"\nstart = [0.0, 0.0, 0.0]\ngoal = [2.4, 0.0]\n'
                    '[[obstacles]]\npolygon = [[1.6, -1.1], [3.2, -1.1], [3.2, 1.0], [1.6, 1.0]]\n')
    assert main(["sitl", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"usv sitl: error: {path}: goal (2.4, 0.0) is inside obstacle 0"
    assert not (tmp_path / "out").exists()  # refused before anything started
