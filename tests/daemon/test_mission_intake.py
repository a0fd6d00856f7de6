"""Ground input never costs the control loop its deadline, every command payload is answered,
and missions outside the operating area are refused at intake (zenoh, MAVLink, the config)."""

from __future__ import annotations

import asyncio
import itertools
import math
import time
from collections import Counter
from pathlib import Path

import pytest
import zenoh
from loopback import free_tcp_port, free_udp_port
from mavlink_gcs import Gcs, vehicle
from pymavlink.dialects.v20 import common as mavlink
from test_mavlink_link import FENCE, MISSION, _mission, _upload, _waypoint
from test_zenoh_link import client

from daemon.app import declare_topics
from daemon.bus import Bus
from daemon.config import ConfigError, load_config
from daemon.control_loop import ControlLoop
from daemon.ground_commands import GroundCommands
from daemon.mavlink_link import MavlinkConfig
from daemon.mavlink_mission import MissionConfig
from daemon.messages import Mission, Obstacle
from daemon.mission_intake import (
    InvalidMissionError,
    MissionLimits,
    check_mission,
    positioning_coverage,
)
from daemon.parameters import ParameterStore
from daemon.schemas import decode, encode
from daemon.telemetry_messages import ArmRequest, CommandReply
from daemon.vehicle_commands import Admission, CommandChannel
from daemon.zenoh_link import ZenohConfig, ZenohLink
from drivers.positioning import Baseline

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "usv.toml"
SQUARE = Obstacle(((2.0, 1.0), (4.0, 1.0), (4.0, 3.0), (2.0, 3.0)))
RATE_HZ = 2.0
GAP_PERIODS = 3
"""The control rate of the deadline test, and the largest gap allowed in the loop's command
stream: the bug stalled the loop 1.5-4.8 s; at 2 Hz a loop starved by a loaded machine is
less likely to miss a deadline than at 10 Hz (a 0.5 s gap was seen at load 9 on 2 cores)."""


def _config(tmp_path: Path, *replace: tuple[str, str], mission: str | None = None):
    text = EXAMPLE.read_text().replace("/var/lib/usv", str(tmp_path / "state")).replace(
        "/var/log/usv", str(tmp_path / "log"))
    if mission is not None:
        replace += (('# mission = "tank.toml"', f'mission = "{mission}"'),)
    for old, new in replace:
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / "usv.toml"
    path.write_text(text)
    return load_config(path)


def test_limits_and_the_operating_area_refuse_with_the_limit():
    area = positioning_coverage(Baseline())  # pilots (0, 0), (2, 0), water at +Y, 10 m range
    assert area.contains(area.centroid) and area.bounds[1] >= 0.0 and area.bounds[3] <= 10.0
    limits = MissionLimits(area=area)
    check_mission(Mission((6.0, 6.0), 0.5, (SQUARE,)), limits)
    cases = [
        (Mission((1e6, 1e6), 0.5), "goal", "goal (1000000.0, 1000000.0) refused: outside the "
                                           "operating area (x -8.0..10.0 m, y 0.0..9.9 m)"),
        (Mission((6.0, -1.0), 0.5), "goal", "outside the operating area"),
        (Mission((6.0, 6.0), 0.5, (Obstacle(((1e6, 1e6), (1e6 + 1, 1e6), (1e6, 1e6 + 1))),)),
         "polygon", "obstacle 0 refused: it reaches more than 10 m outside the operating area"),
        (Mission((6.0, 6.0), 0.5, (SQUARE,) * 101), "size",
         "101 obstacles refused: at most 100 (intake.max_obstacles)"),
        (Mission((6.0, 6.0), 0.5, (Obstacle(tuple((math.cos(t), math.sin(t)) for t in range(
            1001))),)), "size", "obstacles of 1001 vertices refused: at most 1000 in all"),
    ]
    for mission, kind, reason in cases:
        with pytest.raises(InvalidMissionError) as info:
            check_mission(mission, limits)
        assert info.value.kind == kind and reason in str(info.value)


def test_config_defaults_the_area_to_the_positioning_and_checks_its_mission_file(tmp_path):
    cfg = _config(tmp_path)
    assert cfg.mission_limits.area.equals(positioning_coverage(cfg.positioning.baseline))
    d = MissionLimits()  # the example documents the defaults, not other values
    assert (cfg.mission_limits.max_payload_bytes, cfg.mission_limits.max_obstacles,
            cfg.mission_limits.max_vertices, cfg.mission_limits.obstacle_margin_m) == (
        d.max_payload_bytes, d.max_obstacles, d.max_vertices, d.obstacle_margin_m)
    far = tmp_path / "far.toml"
    far.write_text("start = [1.0, 1.0, 0.0]\ngoal = [1e6, 1e6]\n")
    with pytest.raises(ConfigError) as info:
        _config(tmp_path, mission=str(far))
    assert str(info.value).splitlines() == [
        f"{tmp_path / 'usv.toml'}: mission = '{far}' (goal (1000000.0, 1000000.0) refused: "
        "outside the operating area (x -8.0..10.0 m, y 0.0..9.9 m))"]
    cfg = _config(tmp_path, ("# area = [[-8.0, 0.0], [10.0, 0.0], [1.0, 9.9]]",
                             "area = [[0, 0], [2e6, 0], [2e6, 2e6]]"),
                  ("max_payload_bytes = 262144", "max_payload_bytes = 2048"), mission=str(far))
    assert cfg.mission_limits.max_payload_bytes == 2048 and cfg.mission is not None


@pytest.mark.asyncio
async def test_hostile_missions_are_refused_without_costing_the_loop_its_deadline(tmp_path):
    """A 10 MB mission (one obstacle of 260,000 vertices), 100,000 nested brackets and a
    goal at (1e6, 1e6) on cmd/mission, and junk on every command: each gets a refusal with
    its reason, and the control loop running beside the link keeps every deadline."""
    cfg = _config(tmp_path, ("rate_hz = 10.0", f"rate_hz = {RATE_HZ}"),
                  ("rate_hz = 1.0 ", f"rate_hz = {RATE_HZ / 2} "))
    port = free_tcp_port()
    bus = Bus()
    bus.bind_loop(asyncio.get_running_loop())
    declare_topics(bus)
    commands = CommandChannel()
    params = ParameterStore(None)
    control = ControlLoop(bus, cfg, params)
    link = ZenohLink(bus, ZenohConfig("usv7", listen=(f"tcp/127.0.0.1:{port}",),
                                      mission_limits=cfg.mission_limits), commands, params)
    ticks = bus["actuator"].subscribe(10_000)
    ring = [(1.1 + 2.1 * math.cos(k * 2e-5), 5.1 + 2.1 * math.sin(k * 2e-5))
            for k in range(260_000)]
    huge = encode(Mission((1.0, 8.0), 0.5, (Obstacle(tuple(ring)),)))
    assert len(huge) > 9_000_000
    far = encode(Mission((1e6, 1e6), 0.5))
    deep = b"[" * 100_000
    tasks = [asyncio.create_task(t) for t in (
        control.run(), link.run(), GroundCommands(bus, commands, params, lambda: control).run())]

    def ask(session: zenoh.Session, command: str, payload: bytes) -> CommandReply | None:
        for r in session.get(f"usv/usv7/cmd/{command}", payload=payload, timeout=5.0):
            if r.ok is not None:
                return decode(CommandReply, r.ok.payload.to_bytes())
        return None

    loop = asyncio.get_running_loop()
    try:
        await asyncio.sleep(0.5)
        with client(port) as session:
            await asyncio.sleep(0.3)
            sent = [("mission", huge), ("mission", deep), ("mission", far)] + [
                (c, p) for c in ("mode", "arm", "param", "replan", "launch")
                for p in (deep, b"\xff{", b"null")]
            replies = [await loop.run_in_executor(None, ask, session, c, p) for c, p in sent]
        await asyncio.sleep(0.3)
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
    stamps = []
    while (item := ticks.get_nowait()) is not None:
        stamps.append(item.value.t_ns)
    gap = max(b - a for a, b in itertools.pairwise(stamps))
    assert control.overruns == 0 and gap <= GAP_PERIODS * control.period_ns, (
        f"{control.overruns} overruns, largest gap {gap / 1e6:.0f} ms")
    for (command, payload), reply in zip(sent, replies, strict=True):
        assert reply is not None, f"no reply to {command} {payload[:8]!r}"
        assert not reply.accepted and reply.reason, (command, payload[:8])
    assert f"mission of {len(huge):,} bytes refused unread: at most 262,144 bytes" \
        in replies[0].reason
    assert "nested deeper" in replies[1].reason
    assert "goal (1000000.0, 1000000.0) refused: outside the operating area" in replies[2].reason


@pytest.mark.asyncio
async def test_mavlink_uploads_meet_the_same_limits_and_area() -> None:
    port = free_udp_port()
    gcs = Gcs(port)
    limits = MissionLimits(area=positioning_coverage(Baseline()))
    config = MavlinkConfig(url=f"udpout:127.0.0.1:{port}", mission=MissionConfig(limits=limits))
    try:
        async with vehicle(config) as (_, boat):
            await gcs.recv("HEARTBEAT")
            gcs.mav.mission_count_send(1, 1, 65_535, FENCE)
            ack = await gcs.recv("MISSION_ACK")
            assert ack.type == mavlink.MAV_MISSION_NO_SPACE
            assert "65535 fence items refused: at most 1000 (intake.max_vertices)" in (
                await gcs.statustext(lambda t: "refused" in t))
            ack = await _upload(gcs, [_waypoint(gcs.mav, 1e5, 1e5)], MISSION)  # int32 x 1e4
            assert ack.type == mavlink.MAV_MISSION_INVALID_PARAM5_X
            assert "outside the operating area" in (
                await gcs.statustext(lambda t: "operating area" in t))
            assert _mission(boat) is None
    finally:
        gcs.close()


def test_admission_refuses_over_the_rate_and_refills():
    now = [0.0]
    door = Admission(rate=50.0, burst=50.0, clock=lambda: now[0])
    assert sum(door.admit() for _ in range(80)) == 50 and door.refused == 30
    now[0] = 0.1  # five more a tenth of a second later
    assert sum(door.admit() for _ in range(10)) == 5
    assert door.refusal == "refused unread: more than 50 commands a second"


@pytest.mark.asyncio
async def test_a_command_flood_is_answered_at_the_door() -> None:
    """200 commands at once on zenoh: every one answered, those over the link's rate
    refused unread (on zenoh's thread, never reaching the daemon)."""
    port = free_tcp_port()
    bus = Bus()
    commands = CommandChannel()
    link = ZenohLink(bus, ZenohConfig("usv7", listen=(f"tcp/127.0.0.1:{port}",)), commands,
                     ParameterStore(None))
    task = asyncio.create_task(link.run())
    replies: list[CommandReply] = []

    def flood() -> None:
        with client(port) as session:
            time.sleep(0.3)
            for _ in range(200):
                session.get("usv/usv7/cmd/arm", lambda r: replies.append(
                    decode(CommandReply, r.ok.payload.to_bytes())),
                    payload=encode(ArmRequest(False)), timeout=5.0)
            deadline = time.monotonic() + 10.0
            while len(replies) < 200 and time.monotonic() < deadline:
                time.sleep(0.05)

    try:
        await asyncio.sleep(0.5)
        await asyncio.get_running_loop().run_in_executor(None, flood)
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
    reasons = Counter(r.reason for r in replies)
    assert len(replies) == 200 and link.admission.refused >= 100
    assert reasons["refused unread: more than 50 commands a second"] == link.admission.refused
