"""The SITL twins sample the true pose at the clock's time now (issue 18 item 8): with the
event loop late, the plant used to lag the clock (up to 3.7 s at speed 4 under load), so
the twins sent an old pose that the daemon stamped as new and its estimator rejected."""

from __future__ import annotations

import time
from pathlib import Path

from algorithms.model import load_vessel
from algorithms.scenario import load_scenario
from tools.sitl import PLANT_DT, ScaledClock, SitlWorld, vessel_ref

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "scenarios" / "eccbaw.toml"


def test_the_twins_see_the_plant_at_the_clocks_time_even_when_its_task_never_ran(tmp_path):
    scenario = load_scenario(SCENARIO)
    clock = ScaledClock(20.0)
    before_ns = clock.now_ns()
    world = SitlWorld(scenario, load_vessel(vessel_ref(SCENARIO)).limits, tmp_path, clock)
    world.state.nu[0] = (0.2, 0.0, 0.1)  # under way and turning, its stepping task stalled
    after_ns = clock.now_ns()
    time.sleep(0.1)  # 2 s of simulated time
    asked_ns = clock.now_ns()
    x, _ = world.positioning.truth()
    assert (asked_ns - after_ns) / 1e9 - PLANT_DT <= world.t
    assert world.t <= (clock.now_ns() - before_ns) / 1e9
    assert x > 0.2  # moved on at about 0.2 m/s, not the pose at the stall
    assert world.compass.truth().psi > 0.1  # turned on at about 0.1 rad/s
