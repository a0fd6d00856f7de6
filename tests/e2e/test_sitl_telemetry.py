"""Telemetry on the real daemon in SITL: MAVSDK sees the vessel, zenoh carries its state at
the control rate, and the mission's MCAP file has every topic and plots."""

from __future__ import annotations

import asyncio
import math
import socket
import sys
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader

from daemon.cli import main as usv
from daemon.mavlink_link import MavlinkConfig, MavlinkLink
from daemon.mavlink_streams import Origin
from daemon.messages import VehicleState
from daemon.parameters import ParameterStore
from daemon.schemas import decode
from daemon.vehicle_commands import CommandChannel
from daemon.zenoh_link import ZenohConfig, ZenohLink, session_config
from sim.sitl import fly, sitl_daemon

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "scenarios" / "eccbaw.toml"
sys.path.insert(0, str(ROOT / "tests" / "daemon"))
from mavlink_gcs import free_udp_port  # noqa: E402


@pytest.mark.asyncio
async def test_sitl_mission_seen_by_mavsdk_and_zenoh_and_logged(tmp_path) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    udp = free_udp_port()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        tcp = s.getsockname()[1]
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    stamps: list[int] = []
    try:
        async with sitl_daemon(SCENARIO, tmp_path, speed=2.0) as (world, bus):
            commands = CommandChannel()
            links = [
                MavlinkLink(bus, MavlinkConfig(url=f"udpout:127.0.0.1:{udp}",
                                               origin=Origin(63.43, 10.39)),
                            commands, ParameterStore(None)),
                ZenohLink(bus, ZenohConfig("sitl", listen=(f"tcp/127.0.0.1:{tcp}",)),
                          commands, ParameterStore(None)),
            ]
            tasks = [asyncio.create_task(link.run()) for link in links]
            on_bus = bus["state"].subscribe(100_000)
            conf = session_config("peer", (), (f"tcp/127.0.0.1:{tcp}",), False)
            with zenoh.open(conf) as session:
                session.declare_subscriber("usv/sitl/state", lambda sample: stamps.append(
                    decode(VehicleState, sample.payload.to_bytes()).t_ns))
                await sdk.add_any_connection(f"udpin://127.0.0.1:{udp}")
                system = await asyncio.wait_for(sdk.first_autopilot(15.0), 20.0)
                assert system is not None
                telemetry = TelemetryAsync(system)
                heading = await asyncio.wait_for(anext(telemetry.subscribe_heading()), 10)
                ned = await asyncio.wait_for(
                    anext(telemetry.subscribe_position_velocity_ned()), 10)
                X, Y, psi = bus["state"].latest.value.pose
                assert heading.heading_deg == pytest.approx(math.degrees(-psi) % 360, abs=3.0)
                assert ned.position.north_m == pytest.approx(X, abs=0.1)
                assert ned.position.east_m == pytest.approx(-Y, abs=0.1)
                summaries = await fly(world, bus, 1)
                await asyncio.sleep(0.2)
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
    finally:
        sdk.destroy()
    assert summaries[0].plan is not None
    sent = []
    while (item := on_bus.get_nowait()) is not None:
        sent.append(item.value.t_ns)
    window = [t for t in sent if stamps[0] <= t <= stamps[-1]]
    missing = set(window) - set(stamps)
    assert len(window) > 200 and len(missing) < 0.01 * len(window)

    files = sorted((tmp_path / "log").glob("*-mission.mcap"))
    assert len(files) == 1
    with open(files[0], "rb") as f:
        channels = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert channels >= {"state", "mode", "actuator", "health", "events", "mission", "plan",
                        "progress", "model", "heading", "position", "rc", "actuator_output",
                        "plan_request", "learner", "mission_result", "timing"}
    png = tmp_path / "mission.png"
    assert usv(["log", "plot", str(files[0]), "--out", str(png)]) == 0
    assert png.stat().st_size > 20_000

