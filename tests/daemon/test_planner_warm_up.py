"""AUTO waits for the planner: until its worker has loaded the compiled kernels, AUTO is
refused with "planner warming up", from the RC switch and from both ground links (real
zenoh session, real pymavlink ground station), on a real control loop and command handler;
the planner service says not ready until its worker says it has warmed up."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import pytest
import zenoh
from loopback import free_tcp_port, free_udp_port
from mavlink_gcs import Gcs
from pymavlink.dialects.v20 import common as mavlink

from algorithms.scenario import load_scenario
from daemon.app import declare_topics
from daemon.bus import Bus
from daemon.config import load_config
from daemon.control_loop import ControlLoop
from daemon.ground_commands import GroundCommands
from daemon.handoff import PlannerReadiness
from daemon.mavlink_link import MavlinkConfig, MavlinkLink
from daemon.messages import (
    HeadingMeasurement,
    Mission,
    Mode,
    PositionFix,
    RcInput,
    VehicleState,
)
from daemon.parameters import ParameterStore
from daemon.planner_service import PlannerService
from daemon.schemas import decode, encode
from daemon.telemetry_messages import CommandReply, ModeRequest
from daemon.vehicle_commands import CommandChannel
from daemon.zenoh_link import ZenohConfig, ZenohLink, session_config

ROOT = Path(__file__).resolve().parents[2]



@pytest.mark.asyncio
async def test_auto_is_refused_until_the_planner_has_warmed_up() -> None:
    cfg = load_config(ROOT / "examples" / "usv.toml")
    bus = Bus()
    bus.bind_loop(asyncio.get_running_loop())
    declare_topics(bus)
    bus["planner_readiness"].publish(PlannerReadiness(False))  # as the service starts
    bus["mission"].publish(Mission((4.5, -1.0), 0.3))
    params = ParameterStore(None)
    control = ControlLoop(bus, cfg, params)
    switch = "LOW"

    async def feed() -> None:  # fresh sensors, the RC, a confident estimate; one tick each
        while True:
            t = bus.clock.now_ns()
            bus["rc"].publish(RcInput(t, True, switch=switch))
            bus["heading"].publish(HeadingMeasurement(t, 0.0))
            bus["position"].publish(PositionFix(t, (0.0, 0.0), (1e-4, 0.0, 0.0, 1e-4)))
            bus["estimate"].publish(VehicleState(t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                                 tuple([1e-4] + [0.0] * 35), 0.01, 0.01))
            control.tick(t)
            await asyncio.sleep(0.05)

    channel = CommandChannel()
    udp, tcp = free_udp_port(), free_tcp_port()
    gcs = Gcs(udp)
    tasks = [asyncio.create_task(feed()),
             asyncio.create_task(GroundCommands(bus, channel, params, lambda: control).run()),
             asyncio.create_task(MavlinkLink(bus, MavlinkConfig(url=f"udpout:127.0.0.1:{udp}"),
                                             channel, params).run()),
             asyncio.create_task(ZenohLink(bus, ZenohConfig("usv7", listen=(f"tcp/127.0.0.1:"
                                                                           f"{tcp}",)),
                                           channel, params).run())]
    events = bus["events"].subscribe(256)
    try:
        await asyncio.sleep(0.3)
        assert control.modes.command_arm(True, "test") is None
        # the RC switch: refused, latched in HOLD
        switch = "HIGH"
        await asyncio.sleep(0.3)
        assert control.modes.mode is Mode.HOLD
        texts = [e.value.text for e in iter(events.get_nowait, None)]
        assert "AUTO refused: planner warming up" in texts, texts
        switch = "LOW"
        await asyncio.sleep(0.3)
        # MAVLink: MISSION_START is denied, the reason in a STATUSTEXT
        await gcs.recv("HEARTBEAT")
        gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0)
        ack = await gcs.recv("COMMAND_ACK")
        assert ack.result == mavlink.MAV_RESULT_DENIED
        assert "planner warming up" in await gcs.statustext(lambda t: "refused" in t)
        # zenoh: cmd/mode AUTO is refused with the reason
        loop = asyncio.get_running_loop()
        with zenoh.open(session_config("peer", (), (f"tcp/127.0.0.1:{tcp}",), False)) as s:
            await asyncio.sleep(0.3)

            def ask() -> bytes:
                replies = list(s.get("usv/usv7/cmd/mode", payload=encode(ModeRequest(Mode.AUTO)),
                                     timeout=3.0))
                return next(r.ok for r in replies if r.ok is not None).payload.to_bytes()

            reply = decode(CommandReply, await loop.run_in_executor(None, ask))
            assert not reply.accepted and reply.reason == "planner warming up"
            assert control.modes.mode is Mode.HOLD
            # once the planner is ready, the same request is taken
            bus["planner_readiness"].publish(PlannerReadiness(True, "", 0.3))
            await asyncio.sleep(0.2)
            reply = decode(CommandReply, await loop.run_in_executor(None, ask))
            assert reply.accepted, reply.reason
    finally:
        gcs.close()
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)


@pytest.mark.asyncio
async def test_the_planner_service_is_ready_once_its_worker_has_warmed_up() -> None:
    cfg = load_config(ROOT / "examples" / "usv.toml")
    bus = Bus()
    bus.bind_loop(asyncio.get_running_loop())
    declare_topics(bus)
    service = PlannerService(bus, load_scenario(ROOT / "scenarios" / "eccbaw.toml"),
                             cfg.vessel)
    assert bus["planner_readiness"].latest.value == PlannerReadiness(False)  # at once
    readiness = bus["planner_readiness"].subscribe(8)
    task = asyncio.create_task(service.run())
    try:
        seen = []
        while not seen or not seen[-1].ready:
            seen.append((await asyncio.wait_for(readiness.get(), 120.0)).value)
        assert not seen[0].ready and seen[-1].ready and math.isfinite(seen[-1].warm_up_s)
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
