"""How `usv sitl` ends: each mission's summary printed as it ends (a kill -9 keeps it), the
work directory a kill -9 left cleaned on the next start, missions numbered on across runs
on one --out, and a planner failure ending the run at once with its reason (rc 2).

Both runs are real `usv sitl` processes with their own TMPDIR, so the work directories
counted are theirs. About 30 s on 2 cores."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SPEED = "8"


SCENARIO = """
name = "{name}"
vessel = "icebreaker"
start = [0.0, 0.0, 0.0]
goal = [{goal}]
goal_tolerance = 0.3
"""
BLOCK = """
[[obstacles]]
polygon = [[1.6, -1.1], [3.2, -1.1], [3.2, 1.0], [1.6, 1.0]]
"""


def _scenario(tmp_path: Path, name: str, goal: str, obstacles: str = "") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(SCENARIO.format(name=name, goal=goal) + obstacles, encoding="utf-8")
    return path


def test_a_killed_run_keeps_its_summaries_and_the_next_run_cleans_up_and_ends_on_no_plan(
        tmp_path):
    tmp, out = tmp_path / "tmp", tmp_path / "out"
    tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp), "PYTHONUNBUFFERED": "1"}
    printed = tmp_path / "run1.txt"
    ahead = _scenario(tmp_path, "ahead", "1.5, 0.0")
    with open(printed, "wb") as f:
        run1 = subprocess.Popen(
            [sys.executable, "-m", "tools.cli", "sitl", str(ahead),
             "--missions", "2", "--speed", SPEED, "--out", str(out)], cwd=ROOT, env=env,
            stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 150.0
        while not (out / "mission1.png").exists():
            assert run1.poll() is None, printed.read_text()
            assert time.monotonic() < deadline, printed.read_text()
            time.sleep(0.2)
        assert run1.poll() is None  # flying mission 2 when killed
    finally:
        os.killpg(run1.pid, signal.SIGKILL)
        run1.wait()
    text = printed.read_text()
    assert "mission 1:" in text and "  outcome    " in text, text
    assert "mission 2:" not in text
    assert len(list(tmp.glob("usv-sitl-*"))) == 1  # what the kill left behind

    scenario = _scenario(tmp_path, "goal_by_block", "1.5, 0.0", BLOCK)  # outside it, too near
    run2 = subprocess.run(
        [sys.executable, "-m", "tools.cli", "sitl", str(scenario), "--speed", SPEED,
         "--out", str(out)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=150)
    assert run2.returncode == 2, run2.stdout + run2.stderr
    assert "Traceback" not in run2.stderr
    assert run2.stderr.strip().splitlines()[-1] == (
        f"usv sitl: error: {scenario}: mission 2: the planner failed: NoPlanError: no plan: "
        "the goal (1.5, 0) is within half a hull width of an obstacle")
    assert not list(tmp.glob("usv-sitl-*"))  # the stale one and its own
