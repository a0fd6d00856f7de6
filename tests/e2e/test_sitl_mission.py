"""The README's main command: `usv sitl` flies the default scenario to the goal and learns;
its mission log is what Foxglove reads (the project's JSON schemas and Foxglove's own)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from foxglove_log import read_checked

from daemon.foxglove_view import STANDARD_TOPICS
from tools.sitl import SITL_ORIGIN

ROOT = Path(__file__).resolve().parents[2]


def test_sitl_mission_reaches_the_goal(tmp_path):
    out = tmp_path / "out"
    result = subprocess.run(
        [sys.executable, "-m", "tools.cli", "sitl", "--missions", "1", "--speed", "4",
         "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "reached the goal" in result.stdout
    printed = result.stdout + result.stderr
    assert printed.count("re-initialised") == 0, printed  # a healthy mission (#18 item 8)
    assert "learned    b3 = " in result.stdout
    assert (out / "mission1.png").stat().st_size > 10_000
    model = json.loads((out / "state" / "learned_model.json").read_text())
    assert model["missions"] == 1
    (mission_log,) = (out / "log").glob("*-mission.mcap")
    log = read_checked(mission_log)  # every channel the project's JSON schema or Foxglove's
    assert set(log) >= set(STANDARD_TOPICS)
    assert len(log["/usv/fix"]) == len(log["state"]) > 100
    fix, (X, Y, _) = log["/usv/fix"][-1], log["state"][-1]["pose"]
    assert abs(fix.latitude - SITL_ORIGIN.to_global(X, -Y)[0]) < 1e-9
    assert abs(fix.longitude - SITL_ORIGIN.to_global(X, -Y)[1]) < 1e-9
    assert any(len(e.lines[0].points) > 10 for u in log["/usv/plan"] for e in u.entities
               if e.id == "plan" and e.lines)  # the planned path drawn in the 3D panel
