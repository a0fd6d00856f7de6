"""The real start: a plan that arrives after the vessel has left the pose it was planned
from is not flown; the control loop plans again from where the vessel is. A real control
loop on a real bus, the estimate and the planner's answers published by the test."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import numpy as np
import pytest

from algorithms.error_stats import plan_controllers
from algorithms.plan_io import format_plan, parse_plan
from algorithms.scenario import load_scenario
from daemon.app import declare_topics
from daemon.bus import Bus
from daemon.config import load_config
from daemon.control_loop import ControlLoop
from daemon.handoff import PlanReady
from daemon.messages import (
    HeadingMeasurement,
    Mission,
    Mode,
    PlanMessage,
    PositionFix,
    RcInput,
    VehicleState,
)

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = load_scenario(ROOT / "scenarios" / "eccbaw.toml")
COV = np.diag([1e-4, 1e-4, 1e-5, 1e-6, 1e-6, 1e-6])  # sd 1 cm, 0.2 deg: the 10 cm floor


def _estimate(bus: Bus, t_ns: int, pose: tuple[float, float, float]) -> None:
    bus["estimate"].publish(VehicleState(t_ns, pose, (0.0, 0.0, 0.0), tuple(COV.ravel()),
                                         0.01, math.sqrt(1e-5)))


def _answer(bus: Bus, request) -> None:
    """The planner's plan for ``request``, from the start it asked for."""
    plan = SCENARIO.plan(*parse_plan("ebb"), start=np.array(request.start))
    message = PlanMessage(bus.clock.now_ns(), format_plan(plan), "{}", plan.duration, 0.0,
                          plan.duration, request_id=request.request_id)
    bus["plan_ready"].publish(PlanReady(request.request_id, plan,
                                        plan_controllers(SCENARIO.vessel, plan), message))


@pytest.mark.asyncio
async def test_a_plan_from_a_start_the_vessel_has_left_is_planned_again() -> None:
    cfg = load_config(ROOT / "examples" / "usv.toml")
    bus = Bus()
    bus.bind_loop(asyncio.get_running_loop())
    declare_topics(bus)
    control = ControlLoop(bus, cfg)
    requests, events = bus["plan_request"].subscribe(8), bus["events"].subscribe(64)
    bus["mission"].publish(Mission((4.5, -1.0), 0.3))
    t = bus.clock.now_ns()

    def tick(switch: str) -> None:
        nonlocal t
        t += control.period_ns
        bus["rc"].publish(RcInput(t, True, switch=switch))
        bus["heading"].publish(HeadingMeasurement(t, 0.0))  # fresh sensors: no failsafe
        bus["position"].publish(PositionFix(t, (0.0, 0.0), (1e-4, 0.0, 0.0, 1e-4)))
        control.tick(t)

    _estimate(bus, t, (0.0, 0.0, 0.0))
    tick("LOW")  # the start-up latch clears with the switch out of AUTO
    assert control.modes.command_arm(True, "test") is None
    tick("HIGH")
    assert control.modes.mode is Mode.AUTO
    first = requests.get_nowait().value
    assert first.start == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)  # at rest: stays put

    # while the plan is computed the vessel is carried 0.5 m and turned 30 deg
    _estimate(bus, t, (0.4, 0.3, math.radians(30.0)))
    _answer(bus, first)
    tick("HIGH")
    assert control.execution is None  # not flown from where the vessel was
    second = requests.get_nowait().value
    assert second.request_id == first.request_id + 1
    assert second.start == pytest.approx((0.4, 0.3, math.radians(30.0)), abs=1e-6)
    texts = [e.value.text for e in iter(events.get_nowait, None)]
    assert any("starts 0.50 m and 30 deg from the vessel" in x and "re-planning" in x
               for x in texts), texts

    # a plan from where the vessel is (within the limits) is flown
    _estimate(bus, t, (0.43, 0.31, math.radians(32.0)))
    _answer(bus, second)
    tick("HIGH")
    assert control.execution is not None and control.execution.request_id == second.request_id
    assert requests.get_nowait() is None
