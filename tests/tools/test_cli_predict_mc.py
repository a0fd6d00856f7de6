"""`usv predict` and `usv mc`: outputs, and one clear line for every kind of bad input."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tools.cli import main

ROOT = Path(__file__).resolve().parents[2]
ECCBAW = str(ROOT / "scenarios" / "eccbaw.toml")


def test_predict_writes_png_and_a_json_plan_that_predict_accepts(tmp_path, capsys):
    png, out = tmp_path / "p.png", tmp_path / "p.json"
    assert main(["predict", ECCBAW, "--plan", "eccbaw", "--png", str(png), "--json", str(out)]) == 0
    assert png.stat().st_size > 20_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = json.loads(out.read_text())
    assert data["plan"]["plan"].startswith("ec5c5b5aw(")
    plan_file = tmp_path / "plan.json"
    plan_file.write_text(json.dumps(data["plan"]))
    capsys.readouterr()
    assert main(["predict", ECCBAW, "--plan", str(plan_file)]) == 0
    text = capsys.readouterr().out
    assert "5 maneuvers, 45.7 s" in text
    assert "exceed the thrust limit of 1 model unit of tau" in text  # the real actuator


def test_mc_reports_agreement_and_actuator_use(tmp_path, capsys):
    out = tmp_path / "mc.json"
    assert main(["mc", ECCBAW, "--plan", "eccbaw", "--runs", "50", "--json", str(out),
                 "--png", str(tmp_path / "mc.png")]) == 0
    text = capsys.readouterr().out
    assert "thrust saturated" in text and "cross" in text
    data = json.loads(out.read_text())
    assert data["runs"] == 50 and len(data["measured"]["std_e0"]) == len(data["predicted"]["t"])


def test_the_console_script_runs(tmp_path):
    usv = shutil.which("usv") or str(Path(sys.executable).parent / "usv")
    done = subprocess.run([usv, "predict", ECCBAW, "--plan", "eccbaw"], capture_output=True,
                          text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    assert "max cross-track sd" in done.stdout


def _scenario(tmp_path: Path, text: str) -> str:
    path = tmp_path / "s.toml"
    path.write_text(text)
    return str(path)


BASE = """
start = [0.0, 0.0, 0.0]
goal = [3.0, 0.0]
"""

UNSTABLE_VESSEL = (ROOT / "algorithms" / "vessels" / "icebreaker.toml").read_text().replace(
    "a22 = -0.08013", "a22 = 0.05").replace("a23 = 0.006497", "a23 = 0.0").replace(
    "a32 = 0.07146", "a32 = 0.0").replace("b2 = 0.002850", "b2 = 0.0")


@pytest.mark.parametrize(
    ("scenario", "plan", "message"),
    [
        (None, "eccbaw", "cannot read scenario file"),
        ("goal = [1, 2", "eccbaw", "not valid TOML"),
        ("goal = [3.0, 0.0]", "eccbaw", "missing key 'start'"),
        (BASE + "[[obstacles]]\npolygon = [[0, 0], [1, 1]]\n", "eccbaw", "at least 3"),
        (BASE + "[[obstacles]]\npolygon = [[0, 0], [1, 1], [1, 0], [0, 1]]\n", "eccbaw",
         "not simple"),
        (BASE, "ecz", "does not parse at 'z'"),
        (BASE + 'vessel = "unstable.toml"\n', "ebb", "LQR design failed"),
        (BASE + 'vessel = "nowhere.toml"\n', "ebb", "cannot read vessel file"),
        (BASE + "noise_scale = -1\n", "ebb", "s.toml: 'noise_scale' must be >= 0, got -1"),
    ],
)
def test_bad_input_is_one_clear_line(tmp_path, capsys, scenario, plan, message):
    (tmp_path / "unstable.toml").write_text(UNSTABLE_VESSEL)
    path = str(tmp_path / "missing.toml") if scenario is None else _scenario(tmp_path, scenario)
    assert main(["predict", path, "--plan", plan]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err
    assert len(err.splitlines()) == 1 and err.startswith("usv predict: error:")
