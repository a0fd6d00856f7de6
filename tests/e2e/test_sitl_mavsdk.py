"""MAVSDK-Python drives the real daemon in SITL as its users do, and the boat behaves the way
MAVSDK expects of an ArduPilot Rover boat, or refuses with the reason.

flight_mode follows the RC switch (MANUAL, HOLD) and the ground's commands (MISSION);
health turns all-ok when the boat is ready to arm; home and GPS info arrive; the mission
(a waypoint with a speed) and an extra exclusion polygon upload and download unchanged
(within 1e-7 deg, the chart's obstacle first); start_mission goes AUTO (answered once the
plan runs, or as AUTO is entered if planning takes longer), pause_mission holds,
start_mission again re-plans from there and the boat reaches the goal; RTL is denied
with a STATUSTEXT saying why; parameters read and write, and an out-of-range value is
answered at once with the old value; clear_mission leaves no mission, so start_mission
is then denied with "no mission".
"""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path

import pytest

from drivers.rc import SwitchPosition
from tools.sitl import SITL_ORIGIN, sitl_daemon, wait_for

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "scenarios" / "eccbaw.toml"
GOAL, TOLERANCE, SPEED = (4.5, -1.0), 0.3, 0.15  # eccbaw.toml's goal and nominal speed
EXTRA = [(2.0, 2.5), (2.6, 2.5), (2.6, 3.0), (2.0, 3.0)]  # clear of the route, below Y < -1
CHART = [(1.6, -1.1), (3.2, -1.1), (3.2, 1.0), (1.6, 1.0)]
DEG = 1e-7


def lat_lon(x: float, y: float) -> tuple[float, float]:
    """World (X, Y) as latitude and longitude (NED x = X, y = -Y)."""
    return SITL_ORIGIN.to_global(x, -y)


async def first(stream, where=lambda v: True, timeout: float = 20.0):
    """The first value of a MAVSDK subscription satisfying ``where``."""
    async def scan():
        async for value in stream:
            if where(value):
                return value
    return await asyncio.wait_for(scan(), timeout)


@pytest.mark.asyncio
async def test_mavsdk_flies_a_mission_and_every_refusal_says_why(tmp_path) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
    from mavsdk.asyncio.plugins.geofence import GeofenceAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync, MissionError
    from mavsdk.asyncio.plugins.param import ParamAsync, ParamError
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.action import ActionResult
    from mavsdk.plugins.geofence import FenceType, GeofenceData, Point, Polygon
    from mavsdk.plugins.mission import MissionItem, MissionPlan
    from mavsdk.plugins.telemetry import FlightMode

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    texts: list[str] = []
    try:
        async with sitl_daemon(SCENARIO, tmp_path, speed=4.0) as (world, bus):
            clock, tm = world.clock, world.telemetry
            await sdk.add_any_connection(f"udpin://127.0.0.1:{tm.mavlink_port}")
            system = await asyncio.wait_for(sdk.first_autopilot(15.0), 20.0)
            assert system is not None
            telemetry, action = TelemetryAsync(system), ActionAsync(system)
            mission, param = MissionAsync(system), ParamAsync(system)

            async def collect() -> None:
                async for text in telemetry.subscribe_status_text():
                    texts.append(text.text)
            collector = asyncio.create_task(collect())

            # flight_mode follows the RC switch; health is all-ok once ready to arm in HOLD
            world.rc.set(switch=SwitchPosition.MIDDLE, throttle=0.0, azimuth=0.0)
            await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.MANUAL)
            world.rc.set(switch=SwitchPosition.LOW)
            await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD)
            assert await first(telemetry.subscribe_health_all_ok(), bool)
            home = await first(telemetry.subscribe_home())
            x, y = SITL_ORIGIN.to_local(home.latitude_deg, home.longitude_deg)
            X, Y = bus["state"].latest.value.pose[:2]  # home follows the estimate, disarmed
            assert math.hypot(x - X, -y - Y) < 0.1
            gps = await first(telemetry.subscribe_gps_info())
            assert gps.fix_type.name == "FIX_3D"

            # parameters: read, write, and an out-of-range value refused at once
            assert await param.get_param_float("NOM_U") == pytest.approx(SPEED)
            await param.set_param_float("TRIM_DUR", 5.0)
            t0 = time.monotonic()
            with pytest.raises(ParamError):  # MAVSDK retries a PARAM_VALUE that differs at
                await param.set_param_float("NOM_U", 50.0)  # once, then names it TIMEOUT
            assert time.monotonic() - t0 < 2.0  # answered each time, not waited out
            assert await param.get_param_float("NOM_U") == pytest.approx(SPEED)

            # the mission with a speed, and an exclusion polygon beside the chart's obstacle
            lat, lon = lat_lon(*GOAL)
            goal = MissionItem(lat, lon, 0.0, SPEED, True, math.nan, math.nan, None,
                               math.nan, math.nan, TOLERANCE, math.nan, math.nan, None)
            await mission.upload_mission(MissionPlan([goal]))
            polygon = Polygon([Point(*lat_lon(x, y)) for x, y in EXTRA], FenceType.EXCLUSION)
            await GeofenceAsync(system).upload_geofence(GeofenceData([polygon], []))
            in_force = bus["mission"].latest.value
            assert in_force.goal == pytest.approx(GOAL, abs=0.01)  # 1e-7 deg is 1.1 cm
            assert in_force.speed == pytest.approx(SPEED)
            assert len(in_force.obstacles) == 2

            (down,) = (await mission.download_mission()).mission_items
            assert (down.latitude_deg, down.longitude_deg) == pytest.approx((lat, lon), abs=DEG)
            assert down.speed_m_s == pytest.approx(SPEED)
            assert down.acceptance_radius_m == pytest.approx(TOLERANCE)
            fence = (await GeofenceAsync(system).download_geofence()).polygons
            assert [len(p.points) for p in fence] == [4, 4]  # the chart's first
            for polygon, vertices in zip(fence, (CHART, EXTRA), strict=True):
                for point, xy in zip(polygon.points, vertices, strict=True):
                    assert (point.latitude_deg, point.longitude_deg) == pytest.approx(
                        lat_lon(*xy), abs=DEG)

            # RTL is denied, and the STATUSTEXT says why
            with pytest.raises(ActionError) as denied:
                await action.return_to_launch()
            assert denied.value.result is ActionResult.COMMAND_DENIED
            await wait_for(lambda: any("RTL is not supported" in t for t in texts), clock, 5.0,
                           "the RTL refusal")

            # start: accepted once the plan runs; pause holds; start again re-plans and flies
            await action.arm()
            await mission.start_mission()  # answered in AUTO, with the plan or still planning
            await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.MISSION)
            await wait_for(lambda: bus["plan"].latest is not None, clock, 60.0, "the plan")
            await asyncio.sleep(4.0 / clock.speed)
            await mission.pause_mission()
            await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD)
            assert bus["actuator"].latest.value.throttle == 0.0
            results = bus["mission_result"].subscribe(4)
            await mission.start_mission()
            await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.MISSION)
            done = (await asyncio.wait_for(results.get(), 200.0 / clock.speed)).value
            assert done.reached, done
            await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD)

            # clear_mission: no mission, so starting one is denied with the reason
            world.rc.set(switch=SwitchPosition.MIDDLE)  # the latch after the goal clears
            await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.MANUAL)
            world.rc.set(switch=SwitchPosition.LOW)
            await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD)
            await mission.clear_mission()
            assert bus["mission"].latest is None
            with pytest.raises((MissionError, ActionError)):
                await mission.start_mission()
            await wait_for(lambda: any("no mission" in t for t in texts), clock, 5.0,
                           "the no-mission refusal")
            collector.cancel()
    finally:
        print("\n".join(texts))
        sdk.destroy()
