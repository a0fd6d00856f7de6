"""The thesis's four-mission procedure (5.5, Figure 5-14) on the real daemon in SITL:
`usv sitl scenarios/learn_passage.toml --missions 4 --learn b3=0.05 --change b3*2@mission3`.
The daemon's planner plans each mission with the learned model's uncertainty, its learner
learns b3 and widens the posterior by alpha (4.118). Whether alpha flags the change is not
asserted: at the SITL chain's noise its spread from mission to mission is about sqrt(2N)
(README, the four-mission procedure)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SPEED = "4"
ROW = re.compile(r"^\s+(?P<mission>\d) (?P<plan>\S+)\s+(?P<T>[\d.]+)\s+(?P<phit>\S+%) b3\s+"
                 r"(?P<b0>\S+)\s+(?P<sd0>\S+)\s+(?P<bN>\S+)\s+(?P<sdN>\S+)\s+(?P<alpha>\S+)\s+"
                 r"(?P<truth>\S+)$")


def test_four_missions_learn_b3_and_plan_each_mission_with_the_last_posterior(tmp_path):
    out = tmp_path / "out"
    result = subprocess.run(
        [sys.executable, "-m", "tools.cli", "sitl", "scenarios/learn_passage.toml",
         "--missions", "4", "--learn", "b3=0.05", "--change", "b3*2@mission3",
         "--speed", SPEED, "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=400)
    printed = result.stdout + result.stderr
    # 1: a mission ended outside the goal's tolerance, which test_sitl_mission judges
    assert result.returncode in (0, 1), printed
    rows = [m.groupdict() for line in result.stdout.splitlines() if (m := ROW.match(line))]
    assert [r["mission"] for r in rows] == ["1", "2", "3", "4"], printed
    sd0, sdN, alpha, truth = ([float(r[k]) for r in rows] for k in ("sd0", "sdN", "alpha",
                                                                     "truth"))
    assert truth == [-0.0527, -0.0527, -0.1054, -0.1054]  # the change, before mission 3
    assert sd0[0] == 0.05 and sdN[0] < 0.5 * sd0[0], printed  # mission 1 learns b3
    assert all(a >= 1.0 for a in alpha), printed
    planned = [float(x) for x in re.findall(r"model      uncertain b3 sd (\S+)", result.stdout)]
    assert len(planned) == 4 and planned[0] == 0.05, printed
    for k in (1, 2, 3):  # each mission planned with the last one's posterior (alpha applied)
        assert sd0[k] == sdN[k - 1] and abs(planned[k] / sdN[k - 1] - 1) < 0.05, printed
    model = json.loads((out / "state" / "learned_model.json").read_text())
    assert model["missions"] == 4
    assert [row[2] for row in model["alpha_history"]] == pytest.approx(alpha, rel=0.01)
