"""The README's main command: `usv sitl` flies the default scenario to the goal and learns."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_sitl_mission_reaches_the_goal(tmp_path):
    out = tmp_path / "out"
    result = subprocess.run(
        [sys.executable, "-m", "daemon.cli", "sitl", "--missions", "1", "--speed", "4",
         "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "reached the goal" in result.stdout
    printed = result.stdout + result.stderr
    assert printed.count("re-initialised") == 0, printed  # a healthy mission (#18 item 8)
    assert "learned    b3 = " in result.stdout
    assert (out / "mission1.png").stat().st_size > 10_000
    model = json.loads((out / "state" / "learned_model.json").read_text())
    assert model["missions"] == 1
    assert list((out / "log").glob("*-mission.mcap"))
