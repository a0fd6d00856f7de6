"""The zenoh link with real sessions: queryables, commands with replies, state across processes."""

from __future__ import annotations

import asyncio
import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from loopback import free_tcp_port
from telemetry_boat import Boat

from daemon.bus import Bus
from daemon.messages import Mission, Obstacle, VehicleState
from daemon.parameters import ParameterStore
from daemon.schemas import decode, encode
from daemon.telemetry_messages import (
    ArmRequest,
    CommandReply,
    ParameterRequest,
    ParameterTable,
    VehicleStatus,
)
from daemon.vehicle_commands import CommandChannel
from daemon.zenoh_link import ZenohConfig, ZenohLink, session_config

BOAT = Path(__file__).with_name("telemetry_boat.py")



def client(port: int) -> zenoh.Session:
    """A ground-station session connected to the vehicle at ``port``."""
    return zenoh.open(session_config("peer", (), (f"tcp/127.0.0.1:{port}",), False))


def _get(session: zenoh.Session, key: str, payload: bytes | None = None) -> tuple[bytes, float]:
    """The first reply's payload and the round trip in seconds."""
    t0 = time.perf_counter()
    replies = list(session.get(key, payload=payload, timeout=2.0))
    elapsed = time.perf_counter() - t0
    oks = [r.ok for r in replies if r.ok is not None]
    assert oks, f"no reply on {key}"
    return oks[0].payload.to_bytes(), elapsed


def _first_reply_latency(session: zenoh.Session, key: str) -> float:
    """Seconds from the query to its first reply (not to the end of the query)."""
    t0 = time.perf_counter()
    reply = session.get(key, timeout=2.0).recv()
    elapsed = time.perf_counter() - t0
    assert reply.ok is not None, f"{key}: {reply.err.payload.to_string()}"
    return elapsed


@pytest.mark.asyncio
async def test_queryables_and_commands_answer_with_reasons() -> None:
    port = free_tcp_port()
    bus = Bus()
    commands = CommandChannel()
    boat = Boat(bus, commands)
    config = ZenohConfig("usv7", listen=(f"tcp/127.0.0.1:{port}",))
    link = ZenohLink(bus, config, commands, ParameterStore(None))
    tasks = [asyncio.create_task(boat.run()), asyncio.create_task(link.run())]
    loop = asyncio.get_running_loop()
    try:
        await asyncio.sleep(0.5)
        with client(port) as session:
            def ask(key: str, payload: bytes | None = None) -> tuple[bytes, float]:
                return _get(session, f"usv/usv7/{key}", payload)

            await asyncio.sleep(0.3)
            status = decode(VehicleStatus, (await loop.run_in_executor(None, ask, "status"))[0])
            assert status.vehicle_id == "usv7" and status.state is not None
            table = decode(ParameterTable, (await loop.run_in_executor(None, ask, "params"))[0])
            assert {p.name for p in table.parameters} >= {"NOM_U", "LQR_QP1", "LRN_SD_B3"}

            square = Obstacle(((2.0, 1.0), (4.0, 1.0), (4.0, 3.0), (2.0, 3.0)))
            bad = encode(Mission((3.0, 2.0), 0.5, (square,), "test"))
            reply = decode(CommandReply, (await loop.run_in_executor(
                None, ask, "cmd/mission", bad))[0])
            assert not reply.accepted and "inside obstacle 0" in reply.reason
            assert not boat.missions
            broken = json.dumps({"version": 1, "goal_tolerance": 0.5}).encode()
            reply = decode(CommandReply, (await loop.run_in_executor(
                None, ask, "cmd/mission", broken))[0])
            assert not reply.accepted and "goal: missing" in reply.reason
            good = encode(Mission((6.0, -1.0), 0.5, (square,), "test"))
            reply = decode(CommandReply, (await loop.run_in_executor(
                None, ask, "cmd/mission", good))[0])
            assert reply.accepted and boat.missions[-1].goal == (6.0, -1.0)
            assert bus.topic("mission", Mission).latest.value == boat.missions[-1]

            reply = decode(CommandReply, (await loop.run_in_executor(
                None, ask, "cmd/arm", encode(ArmRequest(True))))[0])
            assert reply.accepted and boat.mode.armed
            reply = decode(CommandReply, (await loop.run_in_executor(
                None, ask, "cmd/param", encode(ParameterRequest("NOM_U", 7.0))))[0])
            assert not reply.accepted and "outside" in reply.reason
            reply = decode(CommandReply, (await loop.run_in_executor(
                None, ask, "cmd/launch", b""))[0])
            assert not reply.accepted and "unknown command" in reply.reason
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)


def _start_boats(port: int, ids: str, rate: float, *extra: str) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, str(BOAT), "--ids", ids, "--listen", f"tcp/127.0.0.1:{port}",
         "--rate", str(rate), *extra],
        stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "ready"
    return proc


def _stop(proc: subprocess.Popen) -> int:
    proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise


def test_state_reaches_another_process_at_the_control_rate_and_queries_are_fast() -> None:
    port = free_tcp_port()
    rate = 20.0
    proc = _start_boats(port, "usv1", rate)
    try:
        stamps: list[int] = []
        with client(port) as session:
            session.declare_subscriber(
                "usv/usv1/state",
                lambda s: stamps.append(decode(VehicleState, s.payload.to_bytes()).t_ns))
            time.sleep(10.0)
            latencies = {key: max(_first_reply_latency(session, f"usv/usv1/{key}")
                                  for _ in range(5))
                         for key in ("status", "params", "model", "plan")}
        assert _stop(proc) == 0  # the boat's session closed: no hang at exit
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    gaps = [(b - a) / 1e9 for a, b in itertools.pairwise(stamps)]
    expected = round((stamps[-1] - stamps[0]) / 1e9 * rate) + 1
    loss = 1.0 - len(stamps) / expected
    assert len(stamps) >= 0.95 * 10.0 * rate
    assert loss < 0.01, f"lost {loss:.2%} of {expected}; largest gap {max(gaps):.3f} s"
    assert max(latencies.values()) < 0.1, latencies
