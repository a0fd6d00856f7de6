"""The MAVLink link against real ground-station clients: MAVSDK-Python and pymavlink mavutil.

The vehicle is the in-test boat on a real bus; every client talks to it over loopback UDP.
"""

from __future__ import annotations

import asyncio
import json
import math

import numpy as np
import pytest
from loopback import free_udp_port
from mavlink_gcs import Gcs, vehicle
from pymavlink.dialects.v20 import common as mavlink

from daemon.mavlink_link import MavlinkConfig
from daemon.mavlink_mission import MissionConfig
from daemon.mavlink_streams import CUSTOM_MODES, Origin, heartbeat_fields
from daemon.messages import Mission, Mode, ModeState
from daemon.parameters import PARAMETERS, ParameterStore

FENCE = mavlink.MAV_MISSION_TYPE_FENCE
MISSION = mavlink.MAV_MISSION_TYPE_MISSION


def _waypoint(mav, x: float, y: float, seq: int = 0, radius: float = 0.5):
    """A NAV_WAYPOINT at world (x, y), i.e. NED (x, -y)."""
    return mav.mission_item_int_encode(1, 1, seq, mavlink.MAV_FRAME_LOCAL_NED,
                                       mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, radius, 0.0,
                                       0.0, round(x * 1e4), round(-y * 1e4), 0.0, MISSION)


def _fence(mav, polygons: list[list[tuple[float, float]]], count: int | None = None):
    items = []
    for polygon in polygons:
        for x, y in polygon:
            items.append(mav.mission_item_int_encode(
                1, 1, len(items), mavlink.MAV_FRAME_LOCAL_NED,
                mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, 0, 1,
                float(count or len(polygon)), 0.0, 0.0, 0.0, round(x * 1e4), round(-y * 1e4),
                0.0, FENCE))
    return items


async def _upload(gcs: Gcs, items: list, mission_type: int, reorder: bool = False):
    """Run the upload protocol as a ground station; returns the vehicle's MISSION_ACK."""
    gcs.mav.mission_count_send(1, 1, len(items), mission_type)
    while True:
        msg = await gcs.recv(("MISSION_REQUEST_INT", "MISSION_ACK"))
        if msg.get_type() == "MISSION_ACK":
            return msg
        item = items[msg.seq + 1 if reorder and msg.seq + 1 < len(items) else msg.seq]
        gcs.mav.send(item)


def _mission(boat) -> Mission | None:
    stamped = boat.bus.topic("mission", Mission).latest
    return None if stamped is None else stamped.value


def test_heartbeat_flags_follow_mode_arming_and_failsafe() -> None:
    base, custom, status = heartbeat_fields(ModeState(0, Mode.HOLD, False))
    assert (custom, status) == (CUSTOM_MODES[Mode.HOLD], mavlink.MAV_STATE_STANDBY)
    assert base == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    base, custom, status = heartbeat_fields(ModeState(0, Mode.AUTO, True))
    assert status == mavlink.MAV_STATE_ACTIVE and custom == 10
    assert base & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and base & mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    base, _, status = heartbeat_fields(ModeState(0, Mode.MANUAL, True))
    assert base & mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED and status == mavlink.MAV_STATE_ACTIVE
    _, _, status = heartbeat_fields(ModeState(0, Mode.HOLD, True, failsafe="rc lost"))
    assert status == mavlink.MAV_STATE_CRITICAL
    assert heartbeat_fields(None)[2] == mavlink.MAV_STATE_BOOT


@pytest.mark.asyncio
async def test_mavsdk_sees_position_heading_and_uploads_a_mission() -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission_raw import MissionItem

    port = free_udp_port()
    config = MavlinkConfig(url=f"udpout:127.0.0.1:{port}", origin=Origin(59.9, 10.7))
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        async with vehicle(config) as (_, boat):
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await asyncio.wait_for(sdk.first_autopilot(10.0), 15.0)
            assert system is not None
            telemetry = TelemetryAsync(system)
            heading = await asyncio.wait_for(anext(telemetry.subscribe_heading()), 10)
            ned = await asyncio.wait_for(anext(telemetry.subscribe_position_velocity_ned()), 10)
            X, Y, psi = boat.pose
            assert heading.heading_deg == pytest.approx(math.degrees(-psi) % 360.0, abs=0.02)
            assert ned.position.north_m == pytest.approx(X, abs=1e-3)
            assert ned.position.east_m == pytest.approx(-Y, abs=1e-3)
            goal = MissionItem(0, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_CMD_NAV_WAYPOINT,
                               1, 1, 0.0, 0.8, 0.0, 0.0, 40000, -25000, 0.0, MISSION)
            await MissionRawAsync(system).upload_mission([goal])
            mission = _mission(boat)
            assert mission is not None and mission.goal == pytest.approx((4.0, 2.5))
            assert mission.goal_tolerance == pytest.approx(0.8)
            assert boat.missions == [mission]
    finally:
        sdk.destroy()


@pytest.mark.asyncio
async def test_fence_and_goal_upload_and_refusals() -> None:
    port = free_udp_port()
    gcs = Gcs(port)
    try:
        async with vehicle(MavlinkConfig(url=f"udpout:127.0.0.1:{port}")) as (link, boat):
            await gcs.recv("HEARTBEAT")
            square = [(2.0, 1.0), (4.0, 1.0), (4.0, 3.0), (2.0, 3.0)]
            ack = await _upload(gcs, _fence(gcs.mav, [square]), FENCE)
            assert ack.type == mavlink.MAV_MISSION_ACCEPTED
            assert _mission(boat) is None  # the fence waits for a goal
            ack = await _upload(gcs, [_waypoint(gcs.mav, 6.0, -1.0)], MISSION)
            assert ack.type == mavlink.MAV_MISSION_ACCEPTED
            accepted = _mission(boat)
            assert accepted is not None and accepted.goal == pytest.approx((6.0, -1.0))
            assert accepted.obstacles[0].vertices == tuple(square)

            ack = await _upload(gcs, [_waypoint(gcs.mav, 3.0, 2.0)], MISSION)
            assert ack.type == mavlink.MAV_MISSION_INVALID_PARAM5_X
            text = await gcs.statustext(lambda t: "refused" in t)
            assert "goal (3.0, 2.0) is inside obstacle 0" in text
            ack = await _upload(gcs, _fence(gcs.mav, [[(0, 0), (1, 0)]]), FENCE)
            assert ack.type == mavlink.MAV_MISSION_INVALID_PARAM1
            ack = await _upload(gcs, _fence(gcs.mav, [square]), FENCE, reorder=True)
            assert ack.type == mavlink.MAV_MISSION_INVALID_SEQUENCE
            big = [(5.0, -2.0), (7.0, -2.0), (7.0, 0.0), (5.0, 0.0)]  # covers the goal
            ack = await _upload(gcs, _fence(gcs.mav, [big]), FENCE)
            assert ack.type == mavlink.MAV_MISSION_INVALID
            assert _mission(boat) is accepted  # nothing replaced the mission in force
            assert link.mission is not None and link.mission.uploads_refused == 4

            gcs.mav.mission_request_list_send(1, 1, FENCE)
            count = await gcs.recv("MISSION_COUNT")
            assert count.count == 4 and count.mission_type == FENCE
    finally:
        gcs.close()


@pytest.mark.asyncio
async def test_upload_times_out_when_the_ground_station_goes_quiet() -> None:
    port = free_udp_port()
    gcs = Gcs(port)
    config = MavlinkConfig(url=f"udpout:127.0.0.1:{port}",
                           mission=MissionConfig(item_timeout_s=0.1))
    try:
        async with vehicle(config) as (_, boat):
            await gcs.recv("HEARTBEAT")
            gcs.mav.mission_count_send(1, 1, 1, MISSION)
            ack = await gcs.recv("MISSION_ACK")
            requests = [m for m in gcs.seen if m.get_type() == "MISSION_REQUEST_INT"]
            assert ack.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
            assert len(requests) == config.mission.retries
            assert _mission(boat) is None
    finally:
        gcs.close()


@pytest.mark.asyncio
async def test_mavutil_reads_every_parameter_and_sets_one_persistently(tmp_path) -> None:
    port = free_udp_port()
    gcs = Gcs(port)
    store = ParameterStore(tmp_path)
    try:
        async with vehicle(MavlinkConfig(url=f"udpout:127.0.0.1:{port}"), store) as (_, boat):
            await gcs.recv("HEARTBEAT")
            gcs.mav.param_request_list_send(1, 1)
            values = {}
            while len(values) < len(PARAMETERS):
                msg = await gcs.recv("PARAM_VALUE")
                values[msg.param_id] = msg.param_value
                assert msg.param_count == len(PARAMETERS)
            assert values["NOM_U"] == pytest.approx(0.15)

            gcs.mav.param_set_send(1, 1, b"NOM_U", 0.3, mavlink.MAV_PARAM_TYPE_REAL32)
            echo = await gcs.recv("PARAM_VALUE", where=lambda m: m.param_id == "NOM_U")
            assert echo.param_value == pytest.approx(0.3)
            saved = json.loads((tmp_path / "parameters.json").read_text())
            assert saved["values"]["NOM_U"] == pytest.approx(0.3)
            assert ParameterStore(tmp_path)["NOM_U"] == pytest.approx(0.3)

            gcs.mav.param_set_send(1, 1, b"NOM_U", 9.0, mavlink.MAV_PARAM_TYPE_REAL32)
            echo = await gcs.recv("PARAM_VALUE", where=lambda m: m.param_id == "NOM_U")
            text = await gcs.statustext(lambda t: "PARAM_SET" in t)
            assert echo.param_value == pytest.approx(0.3) and "outside [0.02, 2]" in text

            boat._set_mode(Mode.AUTO, True)  # a mission runs: the daemon refuses changes
            gcs.mav.param_set_send(1, 1, b"TRIM_DUR", 6.0, mavlink.MAV_PARAM_TYPE_REAL32)
            echo = await gcs.recv("PARAM_VALUE", where=lambda m: m.param_id == "TRIM_DUR")
            assert echo.param_value == pytest.approx(5.0)
            assert store["TRIM_DUR"] == 5.0
    finally:
        gcs.close()


@pytest.mark.asyncio
async def test_commands_are_acknowledged_and_planning_reports_progress() -> None:
    port = free_udp_port()
    gcs = Gcs(port)
    config = MavlinkConfig(url=f"udpout:127.0.0.1:{port}")
    try:
        async with vehicle(config, plan_delay_s=1.5) as (_, boat):
            await gcs.recv("HEARTBEAT")
            gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0)
            ack = await gcs.recv("COMMAND_ACK")
            assert ack.result == mavlink.MAV_RESULT_DENIED  # no mission yet
            await _upload(gcs, [_waypoint(gcs.mav, 20.0, 0.0)], MISSION)
            gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1,
                                      0, 0, 0, 0, 0, 0)
            ack = await gcs.recv("COMMAND_ACK")
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED and boat.mode.armed
            gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0)
            results = []
            while not results or results[-1] == mavlink.MAV_RESULT_IN_PROGRESS:
                results.append((await gcs.recv("COMMAND_ACK")).result)
            assert results[0] == mavlink.MAV_RESULT_IN_PROGRESS and len(results) >= 3
            assert results[-1] == mavlink.MAV_RESULT_ACCEPTED and boat.mode.mode is Mode.AUTO
            heartbeat = await gcs.recv("HEARTBEAT", where=lambda m: m.custom_mode != 4)
            assert heartbeat.custom_mode == CUSTOM_MODES[Mode.AUTO]
            assert heartbeat.system_status == mavlink.MAV_STATE_ACTIVE

            gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                      mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 7, 0, 0, 0,
                                      0, 0)
            ack = await gcs.recv("COMMAND_ACK")
            assert ack.result == mavlink.MAV_RESULT_DENIED and boat.mode.mode is Mode.AUTO
            gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                      mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                      CUSTOM_MODES[Mode.HOLD], 0, 0, 0, 0, 0)
            ack = await gcs.recv("COMMAND_ACK")
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED and boat.mode.mode is Mode.HOLD

            gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                      mavlink.MAVLINK_MSG_ID_ATTITUDE, 500_000, 0, 0, 0, 0, 0)
            ack = await gcs.recv("COMMAND_ACK")
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            await gcs.collect(0.3)
            seen = await gcs.collect(2.6)
            # the rate from the boat's own stamps, not from this collector's window (a
            # loaded machine delays or bunches deliveries, not the stream's schedule)
            stamps = [m.time_boot_ms for m in seen if m.get_type() == "ATTITUDE"]
            assert len(stamps) >= 3, stamps
            assert 400 <= np.median(np.diff(stamps)) <= 600, stamps  # 2 Hz, was 10 Hz
            gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                      mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
            version = await gcs.recv("AUTOPILOT_VERSION")
            assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    finally:
        gcs.close()


@pytest.mark.asyncio
async def test_telemetry_in_ned_frame_and_events_as_statustext() -> None:
    port = free_udp_port()
    gcs = Gcs(port)
    try:
        async with vehicle(MavlinkConfig(url=f"udpout:127.0.0.1:{port}")) as (_, boat):
            boat.pose[:] = [3.0, 2.0, 0.5]
            local = await gcs.recv("LOCAL_POSITION_NED", where=lambda m: m.x > 1)
            attitude = await gcs.recv("ATTITUDE", where=lambda m: m.yaw < -0.4)
            assert (local.x, local.y) == pytest.approx((3.0, -2.0))
            assert attitude.yaw == pytest.approx(-0.5)
            status = await gcs.recv("SYS_STATUS")
            assert status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
            assert status.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_SENSOR_GPS
            names: set[str] = set()
            while not {"a11", "b3", "sd_b3"} <= names:
                names.add((await gcs.recv("NAMED_VALUE_FLOAT")).name)
            boat._event("x" * 120)  # longer than one STATUSTEXT
            chunks = [await gcs.recv("STATUSTEXT", where=lambda m: m.id > 0) for _ in range(3)]
            assert [c.chunk_seq for c in chunks] == [0, 1, 2] and len({c.id for c in chunks}) == 1
            assert "".join(c.text for c in chunks) == "boat: " + "x" * 120
    finally:
        gcs.close()
