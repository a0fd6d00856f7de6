"""`usv plan`: summary, PNG, a JSON plan that `usv predict` accepts, one line per no-plan."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tools.cli import main

ROOT = Path(__file__).resolve().parents[2]
NARROW = str(ROOT / "scenarios" / "narrow_passage.toml")


def test_plan_writes_png_and_a_json_plan_that_predict_accepts(tmp_path, capsys):
    png, out = tmp_path / "p.png", tmp_path / "p.json"
    assert main(["plan", NARROW, "--time-only", "--png", str(png), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "predicted Phit" in text and "iterations" in text
    assert "predicted P_goal >99.9% (ending within 0.3 m of the goal" in text
    assert "exceed the thrust limit of 1 model unit of tau" in text  # the real actuator
    assert png.stat().st_size > 20_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = json.loads(out.read_text())
    assert data["time_only"] and data["plan"] == "ew(6,0)" and data["p_goal"] > 0.999
    assert data["saturation"]["thrust_max"] == 1.0 and data["saturation"]["peak"] > 0
    assert main(["predict", NARROW, "--plan", str(out)]) == 0
    assert "40.0 s" in capsys.readouterr().out


def test_plan_with_a_budget_it_does_not_spend_says_the_plan_is_the_least_cost(capsys):
    assert main(["plan", NARROW, "--time-only", "--budget", "600"]) == 0
    assert "the least-cost plan (bound 1.000)" in capsys.readouterr().out


BASE = """
start = [0.0, 0.0, 0.0]
goal = [3.0, 0.0]
[[obstacles]]
polygon = [[1.0, -0.5], [2.0, -0.5], [2.0, 0.5], [1.0, 0.5]]
"""


@pytest.mark.parametrize(
    ("text", "args", "message"),
    [
        (BASE.replace("start = [0.0", "start = [1.5"), [], "no plan: the hull at the start"),
        (BASE.replace("goal = [3.0", "goal = [1.5"), [], "no plan: the goal"),
        (BASE, ["--max-iterations", "1"], "no plan: the search budget of 1 iterations"),
        (BASE, ["--max-iterations", "0"], "--max-iterations must be at least 1"),
        (BASE, ["--budget", "0"], "--budget must be a positive number of seconds"),
    ],
)
def test_no_plan_is_one_clear_line(tmp_path, capsys, text, args, message):
    path = tmp_path / "s.toml"
    path.write_text(text)
    assert main(["plan", str(path), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and err.startswith("usv plan: error:")
