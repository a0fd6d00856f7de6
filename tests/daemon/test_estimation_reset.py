"""The estimator task re-initialises what the sensors contradict for RESET_AFTER readings in
a row: the vessel was carried (position) or turned by hand (heading), as SITL does between
missions. Before the heading reset a mission started after the carry planned and drove from
the previous mission's end heading for ~5 s."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import pytest

from daemon.app import declare_topics
from daemon.bus import Bus
from daemon.config import load_config
from daemon.estimation import RESET_AFTER, EstimatorTask
from daemon.messages import HeadingMeasurement, PositionFix

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "usv.toml"
FIX_COV = (1e-4, 0.0, 0.0, 1e-4)


@pytest.mark.asyncio
async def test_a_vessel_turned_by_hand_gets_its_compass_heading_back() -> None:
    bus = Bus()
    bus.bind_loop(asyncio.get_running_loop())
    declare_topics(bus)
    events = bus["events"].subscribe(64)
    task = EstimatorTask(bus, load_config(EXAMPLE))
    t, dt = 10_000_000_000, 125_000_000  # 8 Hz compass
    task.on_heading(HeadingMeasurement(t, 0.70))
    task.on_fix(PositionFix(t, (0.0, 0.0), FIX_COV))
    for k in range(1, 16):  # settled on 0.70 rad
        task.on_heading(HeadingMeasurement(t + k * dt, 0.70))
    t += 16 * dt
    turned = 0.02  # 39 deg to starboard of where the filter thinks it is
    for k in range(RESET_AFTER - 1):
        task.on_heading(HeadingMeasurement(t + k * dt, turned))
    assert task.estimate is not None and task.estimate.pose[2] == pytest.approx(0.70, abs=0.02)
    task.on_heading(HeadingMeasurement(t + (RESET_AFTER - 1) * dt, turned))
    assert task.estimate.pose[2] == pytest.approx(turned, abs=1e-12)
    assert task.estimate.nu[2] == 0.0
    assert math.sqrt(task.estimate.P[2, 2]) == pytest.approx(math.sqrt(task.heading_var))
    texts = []
    while (item := events.get_nowait()) is not None:
        texts.append(item.value.text)
    assert any("heading re-initialised at 1.1 deg" in x for x in texts), texts
    # and the compass is fused again from there
    task.on_heading(HeadingMeasurement(t + RESET_AFTER * dt, turned + 0.01))
    assert task.consecutive_heading_rejections == 0
    assert task.rejected["heading"] == RESET_AFTER


@pytest.mark.asyncio
async def test_a_vessel_carried_while_under_way_is_re_initialised_once() -> None:
    """Issue 18 item 8: the position reset used to zero the velocity with 5 cm/s confidence,
    so under way at 0.25 m/s every following fix looked wrong again and the estimator
    re-initialised fix after fix (the cascade seen in loaded SITL missions)."""
    bus = Bus()
    bus.bind_loop(asyncio.get_running_loop())
    declare_topics(bus)
    events = bus["events"].subscribe(256)
    task = EstimatorTask(bus, load_config(EXAMPLE))
    speed, period = 0.25, 1 / 1.75  # m/s along X, heading 0; the positioning's ping period
    t0 = 10_000_000_000

    def at(k: int, offset: float = 0.0) -> None:
        t = t0 + int(k * period * 1e9)
        for j in range(4):  # the compass in between
            task.on_heading(HeadingMeasurement(t + j * 125_000_000, 0.0))
        task.on_fix(PositionFix(t, (speed * k * period + offset, 0.0), FIX_COV))

    task.on_heading(HeadingMeasurement(t0, 0.0))
    for k in range(20):  # under way, the filter following
        at(k)
    assert task.estimate is not None and task.estimate.nu[0] == pytest.approx(speed, abs=0.03)
    for k in range(20, 40):  # carried 1 m ahead at once, still under way
        at(k, offset=1.0)
    texts = []
    while (item := events.get_nowait()) is not None:
        texts.append(item.value.text)
    assert sum("re-initialised" in x for x in texts) == 1, texts
    assert task.estimate.nu[0] == pytest.approx(speed, abs=0.03)
