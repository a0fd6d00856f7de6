"""The link behaves as ArduPilot Rover where ground stations rely on it, or refuses saying why.

A mavutil ground station (the wire protocol as QGroundControl and MAVProxy speak it)
against the in-test boat: modes by Rover's numbers, every other mode and PX4-style sub
modes denied with a STATUSTEXT; AUTO answered once the plan runs, a retransmission
answered once; missions with ArduPilot's home item and DO_CHANGE_SPEED, downloaded in the
frame of the upload; fences that keep the chart; the telemetry streams' bits.
"""

from __future__ import annotations

import math

import pytest
from loopback import free_udp_port
from mavlink_gcs import Gcs, vehicle
from pymavlink.dialects.v20 import common as mavlink

from algorithms.scenario import load_scenario
from daemon.bus import Bus
from daemon.mavlink_link import MavlinkConfig
from daemon.mavlink_mission import MissionConfig
from daemon.mavlink_streams import STREAMS, BusView, Origin
from daemon.messages import (
    ActuatorCommand,
    DriverStatus,
    Health,
    Mission,
    Mode,
    ModeState,
    Obstacle,
    VehicleState,
)
from daemon.mission_intake import InvalidMissionError, check_mission
from daemon.planner_service import mission_scenario
from daemon.vehicle_commands import StartMission

ORIGIN = Origin(59.9, 10.7)
MISSION, FENCE = mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
REL = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
CHART = Obstacle(((2.0, 1.0), (4.0, 1.0), (4.0, 3.0), (2.0, 3.0)))
EXTRA = ((6.0, 4.0), (7.0, 4.0), (7.0, 5.0), (6.0, 5.0))


def item(mav, seq: int, command: int, frame: int, xy: tuple[float, float] = (0.0, 0.0),
         p1: float = 0.0, p2: float = 0.0, p3: float = 0.0, mission_type: int = MISSION):
    """A MISSION_ITEM_INT at world (X, Y) in ``frame`` (global: through ORIGIN)."""
    lat, lon = ORIGIN.to_global(xy[0], -xy[1])
    return mav.mission_item_int_encode(1, 1, seq, frame, command, int(seq == 0), 1, p1, p2,
                                       p3, 0.0, round(lat * 1e7), round(lon * 1e7), 0.0,
                                       mission_type)


async def upload(gcs: Gcs, items: list, mission_type: int = MISSION) -> int:
    gcs.mav.mission_count_send(1, 1, len(items), mission_type)
    while True:
        msg = await gcs.recv(("MISSION_REQUEST_INT", "MISSION_ACK"))
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        gcs.mav.send(items[msg.seq])


async def download(gcs: Gcs, mission_type: int = MISSION, request=None) -> list:
    gcs.mav.mission_request_list_send(1, 1, mission_type)
    count = (await gcs.recv("MISSION_COUNT")).count
    out = []
    for seq in range(count):
        (request or gcs.mav.mission_request_int_send)(1, 1, seq, mission_type)
        out.append(await gcs.recv(("MISSION_ITEM_INT", "MISSION_ITEM"),
                                  where=lambda m, s=seq: m.seq == s))
    return out


async def command(gcs: Gcs, cmd: int, *params: float) -> tuple[list[int], str]:
    """COMMAND_LONG; every COMMAND_ACK result up to the final one, and the refusal text."""
    gcs.backlog.clear()
    p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
    gcs.mav.command_long_send(1, 1, cmd, 0, *p)
    results = []
    while not results or results[-1] == mavlink.MAV_RESULT_IN_PROGRESS:
        results.append((await gcs.recv("COMMAND_ACK", 5.0, lambda m: m.command == cmd)).result)
    why = ""
    if results[-1] != mavlink.MAV_RESULT_ACCEPTED:
        why = await gcs.statustext(lambda t: t.startswith("Command refused"))
    return results, why


def latest(boat, name: str, type_: type):
    stamped = boat.bus.topic(name, type_).latest
    return None if stamped is None else stamped.value


@pytest.mark.asyncio
async def test_modes_as_ardupilot_rover_and_every_other_mode_refused_with_the_reason() -> None:
    port = free_udp_port()
    gcs = Gcs(port)
    try:
        async with vehicle(MavlinkConfig(url=f"udpout:127.0.0.1:{port}", origin=ORIGIN)) as (
                _, boat):
            heartbeat = await gcs.recv("HEARTBEAT")
            assert heartbeat.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
            assert heartbeat.type == mavlink.MAV_TYPE_SURFACE_BOAT
            # MAVSDK's PX4-style hold (main mode 4 = PX4 AUTO, sub mode 3 = LOITER)
            results, why = await command(gcs, SET_MODE, CUSTOM, 4, 3)
            assert results == [mavlink.MAV_RESULT_DENIED] and "PX4 sub mode" in why
            for number, text in ((11, "RTL is not supported"), (5, "LOITER is not a mode"),
                                 (15, "GUIDED is not a mode"), (99, "custom mode 99")):
                results, why = await command(gcs, SET_MODE, CUSTOM, number)
                assert results == [mavlink.MAV_RESULT_DENIED] and text in why, why
            results, why = await command(gcs, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
            assert results == [mavlink.MAV_RESULT_DENIED] and "RTL is not supported" in why
            results, why = await command(gcs, SET_MODE, CUSTOM, 10)
            assert results == [mavlink.MAV_RESULT_DENIED] and "no mission" in why

            assert await upload(gcs, [item(gcs.mav, 0, mavlink.MAV_CMD_NAV_WAYPOINT, REL,
                                           (8.0, 0.0))]) == mavlink.MAV_MISSION_ACCEPTED
            assert (await command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))[0] == [
                mavlink.MAV_RESULT_ACCEPTED]
            # AUTO by mode: no IN_PROGRESS, answered once the plan runs; a retransmission
            # (MAVSDK re-sends after 0.5 s) waits for the same answer
            gcs.backlog.clear()
            before = sum(isinstance(c, StartMission) for c in boat.handled)  # the refused one
            for confirmation in (0, 1):
                gcs.mav.command_long_send(1, 1, SET_MODE, confirmation, CUSTOM, 10, 0, 0, 0,
                                          0, 0)
            ack = await gcs.recv("COMMAND_ACK", 5.0, lambda m: m.command == SET_MODE)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED and boat.mode.mode is Mode.AUTO
            starts = [c for c in boat.handled if isinstance(c, StartMission)]
            assert len(starts) == before + 1
            # MAVSDK's MISSION_START after its mode change: the mission already runs
            results, _ = await command(gcs, mavlink.MAV_CMD_MISSION_START)
            assert results == [mavlink.MAV_RESULT_ACCEPTED]
            assert [c for c in boat.handled if isinstance(c, StartMission)] == starts
            results, _ = await command(gcs, mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 0)
            assert results == [mavlink.MAV_RESULT_ACCEPTED] and boat.mode.mode is Mode.HOLD
            gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0,
                                      0, 0, 0)
            home = await gcs.recv("HOME_POSITION")
            assert (home.latitude, home.longitude) == (round(ORIGIN.lat_deg * 1e7),
                                                       round(ORIGIN.lon_deg * 1e7))
    finally:
        gcs.close()


@pytest.mark.asyncio
async def test_missions_with_home_and_speed_download_in_the_frame_of_the_upload() -> None:
    port = free_udp_port()
    gcs = Gcs(port)
    config = MavlinkConfig(url=f"udpout:127.0.0.1:{port}", origin=ORIGIN)
    wp, speed = mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_DO_CHANGE_SPEED
    try:
        async with vehicle(config) as (_, boat):
            await gcs.recv("HEARTBEAT")
            home = item(gcs.mav, 0, wp, mavlink.MAV_FRAME_GLOBAL, (0.0, 0.0))
            goal = item(gcs.mav, 1, wp, REL, (7.5, -2.5), p2=0.4)
            fast = item(gcs.mav, 2, speed, mavlink.MAV_FRAME_MISSION, p1=1, p2=0.3, p3=-1)
            assert await upload(gcs, [home, goal, fast]) == mavlink.MAV_MISSION_ACCEPTED
            mission = latest(boat, "mission", Mission)
            assert mission.goal == pytest.approx((7.5, -2.5), abs=0.01)
            assert (mission.goal_tolerance, mission.speed) == pytest.approx((0.4, 0.3))
            down = await download(gcs)
            assert [(m.command, m.frame) for m in down] == [
                (wp, mavlink.MAV_FRAME_GLOBAL), (wp, REL), (speed, mavlink.MAV_FRAME_MISSION)]
            assert abs(down[1].x - goal.x) <= 1 and abs(down[1].y - goal.y) <= 1  # 1e-7 deg
            assert down[2].param2 == pytest.approx(0.3)
            floats = await download(gcs, request=gcs.mav.mission_request_send)
            assert floats[1].get_type() == "MISSION_ITEM"
            assert floats[1].x == pytest.approx(goal.x / 1e7, abs=1e-5)  # float32 degrees

            two = [home, goal, item(gcs.mav, 2, wp, REL, (9.0, 0.0))]
            assert await upload(gcs, two) == mavlink.MAV_MISSION_UNSUPPORTED
            assert "2 waypoints" in await gcs.statustext(lambda t: "refused" in t)
            slow = item(gcs.mav, 2, speed, mavlink.MAV_FRAME_MISSION, p1=1, p2=5.0, p3=-1)
            assert await upload(gcs, [home, goal, slow]) == mavlink.MAV_MISSION_INVALID_PARAM2
            assert "outside the nominal speed's bounds" in await gcs.statustext(
                lambda t: "refused" in t)
            assert latest(boat, "mission", Mission) is mission  # nothing replaced it

            gcs.mav.mission_clear_all_send(1, 1, MISSION)
            assert (await gcs.recv("MISSION_ACK")).type == mavlink.MAV_MISSION_ACCEPTED
            assert latest(boat, "mission", Mission) is None and not boat.missions
            assert await download(gcs) == []
            assert await upload(gcs, [home]) == mavlink.MAV_MISSION_ACCEPTED  # home only: clear
    finally:
        gcs.close()


@pytest.mark.asyncio
async def test_the_charts_obstacles_stay_through_fence_uploads_and_clears() -> None:
    port = free_udp_port()
    gcs = Gcs(port)
    config = MavlinkConfig(url=f"udpout:127.0.0.1:{port}", origin=ORIGIN,
                           mission=MissionConfig(charted=(CHART,)))
    vertex = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION

    def polygon(vertices, start: int = 0) -> list:
        return [item(gcs.mav, start + k, vertex, REL, xy, p1=len(vertices), mission_type=FENCE)
                for k, xy in enumerate(vertices)]

    try:
        async with vehicle(config) as (_, boat):
            boat.bus.topic("mission", Mission).publish(Mission((9.0, 0.0), 0.5, (CHART,)))
            await gcs.recv("HEARTBEAT")
            assert await upload(gcs, polygon(EXTRA), FENCE) == mavlink.MAV_MISSION_ACCEPTED
            assert len(latest(boat, "mission", Mission).obstacles) == 2
            gcs.backlog.clear()
            down = await download(gcs, FENCE)
            assert [m.param2 for m in down] == [1.0] * 4 + [0.0] * 4  # the chart's first
            assert "items 0-3 charted" in await gcs.statustext(lambda t: t.startswith("Fence"))
            resent = polygon(CHART.vertices) + polygon(EXTRA, 4)  # the download sent back
            assert await upload(gcs, resent, FENCE) == mavlink.MAV_MISSION_ACCEPTED
            assert len(latest(boat, "mission", Mission).obstacles) == 2  # not doubled
            gcs.mav.mission_clear_all_send(1, 1, MISSION)  # the goal: the fence stays
            assert (await gcs.recv("MISSION_ACK")).type == mavlink.MAV_MISSION_ACCEPTED
            assert latest(boat, "mission", Mission) is None
            assert len(await download(gcs, FENCE)) == 8
            goal = item(gcs.mav, 0, mavlink.MAV_CMD_NAV_WAYPOINT, REL, (9.0, 0.0))
            assert await upload(gcs, [goal]) == mavlink.MAV_MISSION_ACCEPTED
            assert len(latest(boat, "mission", Mission).obstacles) == 2
            gcs.mav.mission_clear_all_send(1, 1, FENCE)
            assert (await gcs.recv("MISSION_ACK")).type == mavlink.MAV_MISSION_ACCEPTED
            mission = latest(boat, "mission", Mission)
            assert mission.obstacles == (CHART,)
            assert mission.goal == pytest.approx((9.0, 0.0), abs=0.01)
    finally:
        gcs.close()


def _view(origin: Origin | None = ORIGIN) -> tuple[Bus, BusView]:
    bus = Bus()
    return bus, BusView(bus, origin)


def test_sys_status_bits_gps_and_vfr_hud() -> None:
    bus, view = _view()
    mav = mavlink.MAVLink(None)
    sys_status = STREAMS[mavlink.MAVLINK_MSG_ID_SYS_STATUS]
    ok = (DriverStatus("compass", True, "ok", 8.0, 0), DriverStatus("positioning", True, "ok",
                                                                    2.0, 0))
    bus.topic("health", Health).publish(Health(0, ok))
    bus.topic("mode", ModeState).publish(ModeState(0, Mode.HOLD, False))
    bus.topic("state", VehicleState).publish(VehicleState(0, (1.0, 0.0, 0.5), (0.2, 0.0, 0.0)))
    (msg,) = sys_status(mav, view, 0)
    fence, prearm = mavlink.MAV_SYS_STATUS_GEOFENCE, mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert not msg.onboard_control_sensors_present & fence  # no obstacles: no fence
    assert msg.onboard_control_sensors_health & prearm
    assert msg.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_GPS
    bus.topic("mission", Mission).publish(Mission((9.0, 0.0), 0.5, (CHART,)))
    (msg,) = sys_status(mav, view, 0)
    assert msg.onboard_control_sensors_present & msg.onboard_control_sensors_health & fence
    bus.topic("state", VehicleState).publish(VehicleState(0, (3.0, 2.0, 0.5), (0.0, 0.0, 0.0)))
    bus.topic("mode", ModeState).publish(ModeState(0, Mode.HOLD, False, failsafe="rc_lost"))
    (msg,) = sys_status(mav, view, 0)
    assert not msg.onboard_control_sensors_health & (fence | prearm)  # inside; failsafe

    (gps,) = STREAMS[mavlink.MAVLINK_MSG_ID_GPS_RAW_INT](mav, view, 0)
    assert gps.fix_type == mavlink.GPS_FIX_TYPE_3D_FIX
    assert (gps.lat, gps.lon) == tuple(round(v * 1e7) for v in ORIGIN.to_global(3.0, -2.0))
    bus.topic("health", Health).publish(Health(0, (ok[0], DriverStatus(
        "positioning", True, "stale", 0.0, 0))))
    assert STREAMS[mavlink.MAVLINK_MSG_ID_GPS_RAW_INT](mav, view, 0) == []  # not valid
    bus.topic("actuator", ActuatorCommand).publish(ActuatorCommand(0, -0.5, 0.0))
    bus.topic("state", VehicleState).publish(VehicleState(0, (0.0, 0.0, -math.pi / 2),
                                                          (0.3, 0.4, 0.0)))
    (hud,) = STREAMS[mavlink.MAVLINK_MSG_ID_VFR_HUD](mav, view, 0)
    assert (hud.groundspeed, hud.heading, hud.throttle) == (pytest.approx(0.5), 90, 50)


def test_a_missions_speed_is_the_plans_nominal_speed_within_nom_us_bounds() -> None:
    base = load_scenario("scenarios/eccbaw.toml")
    mission = Mission((4.5, -1.0), 0.3, (), speed=0.25)
    assert mission_scenario(base, mission, base.vessel).U == 0.25
    assert mission_scenario(base, Mission((4.5, -1.0), 0.3), base.vessel).U == base.U
    for speed in (50.0, 0.0, math.nan):  # also what zenoh's cmd/mission could carry
        with pytest.raises(InvalidMissionError, match="NOM_U"):
            check_mission(Mission((4.5, -1.0), 0.3, (), speed=speed))
