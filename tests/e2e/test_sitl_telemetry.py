"""Telemetry on the real daemon in SITL, through the links its config starts: MAVSDK sees
the vessel, zenoh carries its state (the control loop's, per tick) without loss, and the
mission's MCAP file has every topic, the estimator's ``estimate`` too, and plots."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader

from daemon.messages import VehicleState
from daemon.schemas import decode
from daemon.zenoh_link import session_config
from tools.cli import main as usv
from tools.sitl import fly, sitl_daemon

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "scenarios" / "eccbaw.toml"


@pytest.mark.asyncio
async def test_sitl_mission_seen_by_mavsdk_and_zenoh_and_logged(tmp_path) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    stamps: list[int] = []
    try:
        async with sitl_daemon(SCENARIO, tmp_path, speed=2.0) as (world, bus):
            tm = world.telemetry  # the daemon's own links, as its config enables them
            on_bus = bus["state"].subscribe(100_000)
            conf = session_config("peer", (), (tm.zenoh_endpoint,), False)
            with zenoh.open(conf) as session:
                session.declare_subscriber(
                    f"usv/{tm.vehicle_id}/state", lambda sample: stamps.append(
                        decode(VehicleState, sample.payload.to_bytes()).t_ns))
                await sdk.add_any_connection(f"udpin://127.0.0.1:{tm.mavlink_port}")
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
                events = bus["events"].subscribe(1024)
                summaries = await fly(world, bus, 1)
                await asyncio.sleep(0.2)
                fused = bus["estimate"].published
    finally:
        sdk.destroy()
    assert summaries[0].plan is not None
    texts = []
    while (event := events.get_nowait()) is not None:
        texts.append(event.value.text)
    # a plan from rest on the real actuator: the operator is told it relies on more thrust
    assert any("exceed the thrust limit of 1 model unit of tau " in t for t in texts), texts
    sent = []
    while (item := on_bus.get_nowait()) is not None:
        sent.append(item.value.t_ns)
    window = [t for t in sent if stamps[0] <= t <= stamps[-1]]
    missing = set(window) - set(stamps)
    assert len(window) > 200 and len(missing) < 0.01 * len(window)
    assert fused > 0.8 * len(sent)  # the estimator's per-measurement output beside it

    files = sorted((tmp_path / "log").glob("*-mission.mcap"))
    assert len(files) == 1
    with open(files[0], "rb") as f:
        channels = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert channels >= {"state", "estimate", "mode", "actuator", "health", "events", "mission",
                        "plan", "progress", "model", "heading", "position", "rc",
                        "actuator_output", "plan_request", "learner", "mission_result", "timing"}
    png = tmp_path / "mission.png"
    assert usv(["log", "plot", str(files[0]), "--out", str(png)]) == 0
    assert png.stat().st_size > 20_000

