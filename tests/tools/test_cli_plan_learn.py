"""`usv plan --learn`: the integrated planner's summary, JSON, prior file and bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from algorithms.model import PARAM_INDEX, load_vessel
from daemon.model_store import StoredModel, save_model
from tools.cli import main

SCENARIO = """
start = [0.0, 0.0, 0.0]
goal = [3.0, 0.0]
[[obstacles]]
polygon = [[1.0, -0.8], [1.6, -0.8], [1.6, -0.3], [1.0, -0.3]]
"""


@pytest.fixture()
def scenario(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO)
    return str(path)


def test_plan_with_model_uncertainty_prints_both_phits_and_the_end_sd(tmp_path, capsys,
                                                                      scenario):
    out = tmp_path / "plan.json"
    assert main(["plan", scenario, "--learn", "b3=0.01,a33=0.02", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "were the model known; 4 quadrature points (n_H = 2)" in text
    assert "a33 = -0.1047: sd 0.02 a priori" in text and "b3 = -0.0527: sd 0.01 a priori" in text
    data = json.loads(out.read_text())
    risk = data["model_uncertainty"]
    assert risk["free"] == ["a33", "b3"] and len(risk["points"]) == 4
    assert sum(p["weight"] for p in risk["points"]) == pytest.approx(1.0)
    assert risk["p_hit"] == pytest.approx(data["p_hit"])
    assert 0.0 <= data["p_hit_known"] <= 1.0
    sd = risk["parameter_sd"]["b3"]
    assert sd[0] == pytest.approx(0.01) and sd[-1] <= sd[0]


def test_the_prior_file_gives_the_estimate(tmp_path, capsys, scenario):
    vessel = load_vessel()
    beta = vessel.beta.copy()
    beta[PARAM_INDEX["b3"]] = -0.06
    save_model(tmp_path, StoredModel(vessel.name, beta, np.eye(10) * 1e-4))
    assert main(["plan", scenario, "--learn", "b3=0.01", "--quadrature", "1", "--prior",
                 str(tmp_path / "learned_model.json")]) == 0
    assert "b3 = -0.06: sd 0.01 a priori" in capsys.readouterr().out


@pytest.mark.parametrize(("args", "message"), [
    (["--learn", "b4=0.1"], "--learn 'b4=0.1' is not NAME=STD"),
    (["--learn", "b3=0"], "standard deviation must be > 0"),
    (["--learn", "b3=nan"], "standard deviation must be > 0"),
    (["--learn", "b3=0.1,b3=0.2"], "--learn names b3 twice"),
    (["--learn", "b3=0.1", "--quadrature", "two"], "--quadrature 'two' is not a whole number"),
    (["--learn", "b3=0.1", "--quadrature", "0"], "--quadrature must be at least 1"),
    (["--learn", "a11=0.1,b3=0.1,a33=1", "--quadrature", "11"], "at most 1000 points"),
    (["--quadrature", "2"], "--quadrature needs --learn"),
    (["--learn", "b3=0.1", "--prior", "missing.json"], "--prior missing.json:"),
])
def test_bad_learning_input_is_one_clear_line(capsys, scenario, args, message):
    assert main(["plan", scenario, *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and err.startswith("usv plan: error:")
