"""Ground stations command the real daemon in SITL through its own MAVLink and zenoh links.

pymavlink's mavutil as a ground station is refused arming while the RC is in MANUAL (with
the reason), arms in HOLD, uploads a mission (fence and goal) and starts it: the answer
comes once the daemon planned that mission, which it then flies to the goal; zenoh's
``cmd/mode`` gets a reply that says accepted or why not; while a mission runs, neither a
new mission nor a planning parameter is accepted.
"""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path

import pytest
import zenoh
from pymavlink.dialects.v20 import common as mavlink

from daemon.messages import Mode
from daemon.telemetry_messages import ModeRequest
from daemon.zenoh_link import session_config
from drivers.rc import SwitchPosition
from tools.ground_station import send_command
from tools.sitl import sitl_daemon, wait_for

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "scenarios" / "eccbaw.toml"
BLOCK = [(1.6, -1.1), (3.2, -1.1), (3.2, 1.0), (1.6, 1.0)]  # eccbaw.toml's obstacle
GOAL, TOLERANCE = (4.5, -1.0), 0.3
sys.path.insert(0, str(ROOT / "tests" / "daemon"))
from mavlink_gcs import Gcs  # noqa: E402

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
AUTO = 10  # ArduPilot Rover's custom_mode numbers
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def _item(mav, seq: int, command: int, x: float, y: float, p1: float, p2: float,
          mission_type: int):
    """A MISSION_ITEM_INT at world (x, y), i.e. NED (x, -y)."""
    return mav.mission_item_int_encode(1, 1, seq, mavlink.MAV_FRAME_LOCAL_NED, command, 0, 1,
                                       p1, p2, 0.0, 0.0, round(x * 1e4), round(-y * 1e4), 0.0,
                                       mission_type)


async def _upload(gcs: Gcs, items: list, mission_type: int) -> int:
    """The MAVLink mission upload as a ground station runs it; the MISSION_ACK's result."""
    gcs.mav.mission_count_send(1, 1, len(items), mission_type)
    while True:
        msg = await gcs.recv(("MISSION_REQUEST_INT", "MISSION_ACK"), timeout=5.0)
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        gcs.mav.send(items[msg.seq])


async def _command(gcs: Gcs, command: int, p1: float, p2: float = 0.0) -> tuple[int, str]:
    """COMMAND_LONG; the final COMMAND_ACK's result and, if refused, the STATUSTEXT why."""
    gcs.backlog.clear()
    gcs.mav.command_long_send(1, 1, command, 0, p1, p2, 0, 0, 0, 0, 0)
    ack = await gcs.recv("COMMAND_ACK", timeout=5.0, where=lambda m: m.command == command
                         and m.result != mavlink.MAV_RESULT_IN_PROGRESS)
    why = ""
    if ack.result != mavlink.MAV_RESULT_ACCEPTED:
        why = await gcs.statustext(lambda t: t.startswith("Command refused"))
    return ack.result, why


async def _zenoh_mode(session: zenoh.Session, vehicle: str, mode: Mode):
    return await asyncio.to_thread(send_command, session, vehicle, "mode", ModeRequest(mode),
                                   5.0)


@pytest.mark.asyncio
async def test_ground_stations_command_the_real_daemon_and_its_rules_hold(tmp_path) -> None:
    async with sitl_daemon(SCENARIO, tmp_path, speed=2.0) as (world, bus):
        clock, tm = world.clock, world.telemetry
        gcs = Gcs(tm.mavlink_port)
        conf = session_config("peer", (), (tm.zenoh_endpoint,), False)
        try:
            with zenoh.open(conf) as session:
                await gcs.recv("HEARTBEAT", timeout=10.0)
                await wait_for(lambda: bus["state"].latest is not None, clock, 30.0,
                               "a state estimate")
                await wait_for(lambda: bus["planner_readiness"].latest.value.ready, clock,
                               120.0 * clock.speed, "the planner (AUTO is refused until then)")

                def mode_is(mode: Mode) -> bool:
                    return bus["mode"].latest is not None and bus["mode"].latest.value.mode \
                        is mode

                # RC in MANUAL: it overrides every ground command, so both are refused
                world.rc.set(switch=SwitchPosition.MIDDLE, throttle=0.0, azimuth=0.0)
                await wait_for(lambda: mode_is(Mode.MANUAL), clock, 10.0, "MANUAL")
                result, why = await _command(gcs, ARM, 1.0)
                assert result == mavlink.MAV_RESULT_DENIED
                assert "arm only in HOLD (mode is MANUAL)" in why
                reply = await _zenoh_mode(session, tm.vehicle_id, Mode.AUTO)
                assert not reply.accepted and "RC switch is in MANUAL" in reply.reason
                assert not bus["mode"].latest.value.armed

                # RC at HOLD: zenoh's mode command is accepted; AUTO is refused disarmed
                world.rc.set(switch=SwitchPosition.LOW)
                await wait_for(lambda: mode_is(Mode.HOLD), clock, 10.0, "HOLD")
                reply = await _zenoh_mode(session, tm.vehicle_id, Mode.HOLD)
                assert reply.accepted and reply.reason == ""
                result, why = await _command(gcs, SET_MODE, CUSTOM, AUTO)
                assert result == mavlink.MAV_RESULT_DENIED and "not armed" in why

                # mavutil arms, uploads the mission and starts it: the daemon plans and flies
                result, _ = await _command(gcs, ARM, 1.0)
                assert result == mavlink.MAV_RESULT_ACCEPTED
                await wait_for(lambda: bus["mode"].latest.value.armed, clock, 5.0, "armed")
                fence = [_item(gcs.mav, k, mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
                               x, y, len(BLOCK), 0.0, mavlink.MAV_MISSION_TYPE_FENCE)
                         for k, (x, y) in enumerate(BLOCK)]
                assert await _upload(gcs, fence, mavlink.MAV_MISSION_TYPE_FENCE) == \
                    mavlink.MAV_MISSION_ACCEPTED
                goal = [_item(gcs.mav, 0, mavlink.MAV_CMD_NAV_WAYPOINT, *GOAL, 0.0, TOLERANCE,
                              mavlink.MAV_MISSION_TYPE_MISSION)]
                assert await _upload(gcs, goal, mavlink.MAV_MISSION_TYPE_MISSION) == \
                    mavlink.MAV_MISSION_ACCEPTED
                mission = bus["mission"].latest.value
                assert mission.goal == pytest.approx(GOAL) and len(mission.obstacles) == 1
                assert mission.goal_tolerance == pytest.approx(TOLERANCE)

                plans, results = bus["plan"].subscribe(4), bus["mission_result"].subscribe(4)
                result, why = await _command(gcs, mavlink.MAV_CMD_MISSION_START, 0.0)
                assert result == mavlink.MAV_RESULT_ACCEPTED, why
                plan = plans.get_nowait().value  # accepted once its plan was published
                heartbeat = await gcs.recv("HEARTBEAT", timeout=5.0,
                                           where=lambda m: m.custom_mode == AUTO)
                assert heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED

                # while it flies, a mission cannot be replaced and planning values cannot change
                assert await _upload(gcs, goal, mavlink.MAV_MISSION_TYPE_MISSION) != \
                    mavlink.MAV_MISSION_ACCEPTED
                refused = await gcs.statustext(lambda t: "mission is running" in t)
                assert "switch to HOLD" in refused
                gcs.mav.param_set_send(1, 1, b"NOM_U", 0.2, mavlink.MAV_PARAM_TYPE_REAL32)
                text = await gcs.statustext(lambda t: t.startswith("PARAM_SET refused"))
                assert "cannot change while a mission runs" in text

                done = (await asyncio.wait_for(results.get(), 200.0 / clock.speed)).value
                assert done.request_id == plan.request_id
                assert done.reached, done
                await wait_for(lambda: mode_is(Mode.HOLD), clock, 10.0, "HOLD at the goal")
        finally:
            gcs.close()
