"""Each twin through its real driver over a pseudo-terminal (pyserial via SerialLink)."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest
from driver_harness import Collector

from drivers import positioning, tcm2
from drivers.common import DriverHealth
from drivers.positioning import Baseline, PositioningDriver, PositionMeasurement, intersect
from drivers.tcm2 import CompassMeasurement, HeadingFrame, Tcm2Driver
from sim.twins.compass import CompassTruth, CompassTwin
from sim.twins.positioning import PositioningTwin


async def _stop(tasks: list[asyncio.Task]) -> None:
    for task in tasks:
        task.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)


@pytest.mark.asyncio
async def test_compass_twin_round_trips_at_8_hz() -> None:
    loop = asyncio.get_running_loop()
    frame = HeadingFrame(mounting_offset_deg=3.0, declination_deg=-14.5, x_axis_bearing_deg=30.0)
    start = loop.time()
    twin = CompassTwin(
        lambda: CompassTruth(psi=0.4 * (loop.time() - start), pitch=0.05, roll=-0.1),
        frame=frame,
        heading_noise_deg=0.3,
        tilt_noise_deg=0.1,
        seed=1,
    )
    sink = Collector()
    health = DriverHealth("compass")
    driver = Tcm2Driver(tcm2.serial_link(twin.path, health), sink, health=health, frame=frame)
    tasks = [asyncio.create_task(twin.run()), asyncio.create_task(driver.run())]
    await sink.wait_for(14)
    await _stop(tasks)

    received = [m for m, _ in sink.items]
    assert all(isinstance(m, CompassMeasurement) for m in received)
    sent = list(twin.sent)[-len(received) :]
    for measurement, reading in zip(received, sent, strict=True):
        assert measurement.heading_deg == reading.heading_deg
        assert measurement.psi == pytest.approx(frame.psi(reading.heading_deg))
        assert measurement.pitch == pytest.approx(math.radians(reading.pitch_deg))
        assert measurement.roll == pytest.approx(math.radians(reading.roll_deg))
        assert measurement.field_ut == reading.field_ut
    health = sink.items[-1][1]
    assert health.rate_hz == pytest.approx(8.0, rel=0.1)
    assert health.checksum_errors == health.resyncs == health.dropped_frames == 0
    # the heading follows the truth to within the noise and the 0.1 deg print resolution
    last_truth = 0.4 * (received[-1].t_ns / 1e9 - start)
    assert math.cos(received[-1].psi - last_truth) > math.cos(math.radians(3.0))


@pytest.mark.asyncio
async def test_compass_twin_nmea_mode_round_trips() -> None:
    twin = CompassTwin(lambda: CompassTruth(psi=-1.0), rate_hz=40.0)
    twin.nmea = True
    sink = Collector()
    health = DriverHealth("compass")
    driver = Tcm2Driver(tcm2.serial_link(twin.path, health), sink, health=health,
                        configure=False)
    tasks = [asyncio.create_task(twin.run()), asyncio.create_task(driver.run())]
    await sink.wait_for(3)
    await _stop(tasks)
    measurement = sink.items[-1][0]
    assert isinstance(measurement, CompassMeasurement)
    assert measurement.psi == pytest.approx(-1.0, abs=1e-3) and measurement.pitch is None


BASE = Baseline(positions=((0.0, 0.0), (3.0, 0.0)), range_sigma_m=0.005)


@pytest.mark.asyncio
async def test_positioning_twin_round_trips_at_1_75_hz() -> None:
    twin = PositioningTwin(lambda: (1.2, 2.5), baseline=BASE, range_noise_m=0.005, seed=2)
    sink = Collector()
    health = DriverHealth("positioning")
    driver = PositioningDriver(positioning.serial_link(twin.path, health), sink, health=health,
                               baseline=BASE)
    tasks = [asyncio.create_task(twin.run()), asyncio.create_task(driver.run())]
    await sink.wait_for(4)
    await _stop(tasks)

    received = [m for m, _ in sink.items]
    assert all(isinstance(m, PositionMeasurement) for m in received)
    sent = list(twin.delivered)[-len(received) :]
    for measurement, (a, b) in zip(received, sent, strict=True):
        assert measurement.ranges_m == (a.range_m, b.range_m)
        np.testing.assert_allclose(measurement.xy, intersect(a.range_m, b.range_m, BASE).xy)
        assert np.linalg.norm(measurement.xy - [1.2, 2.5]) < 0.05
    health = sink.items[-1][1]
    assert health.rate_hz == pytest.approx(1.75, rel=0.1)
    assert health.rejected == 0


@pytest.mark.asyncio
async def test_dropped_radio_packets_lose_pings_not_correctness() -> None:
    twin = PositioningTwin(
        lambda: (1.0, 2.0), baseline=BASE, drop_probability=0.3, rate_hz=25.0, seed=3
    )
    sink = Collector()
    health = DriverHealth("positioning")
    driver = PositioningDriver(positioning.serial_link(twin.path, health), sink, health=health,
                               baseline=BASE, pair_window_s=0.02)
    tasks = [asyncio.create_task(twin.run()), asyncio.create_task(driver.run())]
    await sink.wait_for(8)
    twin.drop_probability = 0.0  # the last ping's lines all arrive, flushing any pending range
    await sink.wait_for(len(sink.items) + 1)
    await _stop(tasks)

    pings = list(twin.delivered)
    complete = sum(len(ranges) == 2 for ranges in pings)
    single = sum(len(ranges) == 1 for ranges in pings)
    assert twin.dropped_packets > 0 and single > 0
    assert len(sink.items) == complete
    assert driver.health.rejections.get("unpaired", 0) == single
    assert driver.health.state == "ok"
    for measurement, _ in sink.items:
        np.testing.assert_allclose(measurement.xy, [1.0, 2.0], atol=2e-3)
