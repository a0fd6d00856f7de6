"""The fault matrix in SITL (#18): the faults not already made by the failsafe tests
(``tests/daemon/test_modes_failsafes.py``: RC loss, compass stale, position dropout, planner
worker crash, learner refusal), in one daemon run, each seconds long.

In HOLD: a zenoh ground session gone and back, the MAVLink ground station gone and back, the
wall clock stepped by +1 h and -1 h. In one AUTO mission: position outliers, the learner's
worker killed, an actuator channel vanishing, the disk full; the mission goes on through
all of them. In a second: compass garbage, which ends in the compass_stale failsafe.
"""

from __future__ import annotations

import asyncio
import itertools
import multiprocessing
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader

import daemon.recorder
from daemon.messages import Mode
from daemon.zenoh_link import session_config
from drivers.rc import SwitchPosition
from tools.sitl import arm, sitl_daemon, wait_for

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "scenarios" / "eccbaw.toml"
sys.path.insert(0, str(ROOT / "tests" / "daemon"))
from mavlink_gcs import Gcs  # noqa: E402

SPEED = 4.0
HOUR_S = 3600.0


def _mode(bus):
    return bus["mode"].latest.value


def _drain(sub) -> list:
    out = []
    while (item := sub.get_nowait()) is not None:
        out.append(item.value)
    return out


def _state_log_offsets(log_dir: Path) -> list[int]:
    """log_time - publish_time (wall clock - bus clock) of every ``state`` message in the
    newest file (open: read to its last chunk)."""
    newest = max(log_dir.glob("*.mcap"), key=lambda f: f.stat().st_mtime_ns)
    times = []
    with open(newest, "rb") as f:
        try:
            for _, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                if channel.topic == "state":
                    times.append(message.log_time - message.publish_time)
        except McapError:
            pass
    return times


async def _zenoh_states(endpoint: str, vehicle: str, wanted: int = 5) -> int:
    """State messages a fresh zenoh ground session receives, up to ``wanted`` (15 s at most)."""
    received = []
    with zenoh.open(session_config("peer", (), (endpoint,), False)) as session:
        session.declare_subscriber(f"usv/{vehicle}/state", received.append)
        for _ in range(300):
            if len(received) >= wanted:
                break
            await asyncio.sleep(0.05)
        return len(received)


async def _stepped_wall_clock(monkeypatch, step_s: float, seconds: float) -> None:
    """The wall clock (time.time, time.time_ns) ``step_s`` off for ``seconds`` (wall)."""
    real, real_ns = time.time, time.time_ns
    monkeypatch.setattr(time, "time", lambda: real() + step_s)
    monkeypatch.setattr(time, "time_ns", lambda: real_ns() + int(step_s * 1e9))
    await asyncio.sleep(seconds)
    monkeypatch.setattr(time, "time", real)
    monkeypatch.setattr(time, "time_ns", real_ns)


def _truth_at(world, t_ns: int) -> np.ndarray:
    """The plant's true (X, Y) at bus time ``t_ns`` (from its track)."""
    track = np.array(world.track)
    t = (t_ns - world._start_ns) / 1e9
    return np.array([np.interp(t, track[:, 0], track[:, k]) for k in (1, 2)])


class Events:
    """Every event the daemon publishes, collected as it comes."""

    def __init__(self, bus) -> None:
        self.seen: list = []
        self._sub = bus["events"].subscribe(1024)
        self._task = asyncio.create_task(self._collect())

    async def _collect(self) -> None:
        while True:
            self.seen.append((await self._sub.get()).value)

    def texts(self, since: int = 0) -> list[tuple[str, str, str]]:
        return [(e.severity.value, e.source, e.text) for e in self.seen[since:]]

    def has(self, words: str, since: int = 0) -> bool:
        return any(words in text for _, _, text in self.texts(since))

    def close(self) -> None:
        self._task.cancel()
        self._sub.close()


async def _garbage(device, seconds: float) -> None:
    """Random bytes on the line instead of the device's words."""
    rng = np.random.default_rng(7)
    for _ in range(round(seconds / 0.02)):
        device.send(rng.integers(0, 256, 48, dtype=np.uint8).tobytes())
        await asyncio.sleep(0.02)


@pytest.mark.asyncio
async def test_every_fault_ends_in_a_known_state(tmp_path, monkeypatch) -> None:
    async with sitl_daemon(SCENARIO, tmp_path, speed=SPEED) as (world, bus):
        clock, tm = world.clock, world.telemetry
        events = Events(bus)
        gcs = Gcs(tm.mavlink_port)
        try:
            await gcs.recv("HEARTBEAT", timeout=20.0)
            await wait_for(lambda: bus["state"].latest is not None, clock, 30.0, "estimate")

            # zenoh: a ground session gone and back sees the state stream again
            assert await _zenoh_states(tm.zenoh_endpoint, tm.vehicle_id) >= 5
            assert await _zenoh_states(tm.zenoh_endpoint, tm.vehicle_id) >= 5

            # MAVLink: the ground station gone for 2 s, then back on its port
            gcs.close()
            await asyncio.sleep(2.0)
            gcs = Gcs(tm.mavlink_port)
            await gcs.recv("HEARTBEAT", timeout=5.0)

            # the wall clock steps by +1 h and back: the log's times do not jump
            await _stepped_wall_clock(monkeypatch, HOUR_S, 1.0)
            await _stepped_wall_clock(monkeypatch, -HOUR_S, 1.0)
            await asyncio.sleep(1.0)  # the recorder's flush
            offsets = _state_log_offsets(tmp_path / "log")
            assert len(offsets) > 20 and len(set(offsets)) == 1
            assert not [t for t in events.texts() if t[0] == "CRITICAL"], events.texts()
            assert _mode(bus).mode is Mode.HOLD

            # one mission through position outliers, a learner crash, an actuator error and
            # a full disk: each is reported and the mission goes on in AUTO to its end
            await arm(world, bus)
            monkeypatch.setattr(daemon.recorder, "open", lambda path, mode: open(  # noqa: SIM115
                "/dev/full", mode), raising=False)  # the mission's file: ENOSPC
            mission_start = len(events.seen)
            results = bus["mission_result"].subscribe(4)
            world.rc.set(switch=SwitchPosition.HIGH)
            await wait_for(lambda: bus["plan_ready"].latest is not None, clock, 60.0 * SPEED,
                           "a plan")
            await wait_for(lambda: abs(world.pwm.inputs().throttle) > 0.05, clock, 120.0,
                           "thrust")
            # the file's buffer meets the full disk when it first flushes
            await wait_for(lambda: events.has("flight log stopped: No space left on device",
                                              mission_start), clock, 30.0, "the log's stop")

            rejected = bus["estimate"].latest.value.position_rejected
            truth, pings = world.positioning.truth, itertools.count()
            world.positioning.truth = lambda: (
                (truth()[0] + 3.0, truth()[1]) if next(pings) % 2 == 0 else truth())
            await clock.sleep(6.0)  # 10 pings, every other one 3 m off
            world.positioning.truth = truth
            assert bus["estimate"].latest.value.position_rejected - rejected >= 4
            state = bus["state"].latest.value
            assert np.hypot(*(np.array(state.pose[:2]) - _truth_at(world, state.t_ns))) < 0.3

            learners = [p for p in multiprocessing.active_children() if p.name != "usv-planner"]
            assert learners
            for p in learners:
                os.kill(p.pid, signal.SIGKILL)
            world.pwm.remove_channel(1)  # the azimuth servo's channel vanishes
            await wait_for(lambda: events.has("actuators on") and events.has(": working",
                           mission_start), clock, 20.0, "the actuators working again")
            done = (await asyncio.wait_for(results.get(), 300.0 / SPEED)).value
            await wait_for(lambda: events.has("task learner", mission_start), clock, 20.0,
                           "the learner's crash reported")
            texts = events.texts(mission_start)
            assert not [t for t in texts if "failsafe" in t[2]], texts
            assert done.reached, (done, texts)
            await wait_for(lambda: _mode(bus).mode is Mode.HOLD, clock, 10.0, "HOLD at the goal")

            # compass garbage in AUTO: no valid heading, the compass_stale failsafe, HOLD
            world.rc.set(switch=SwitchPosition.LOW)
            await wait_for(lambda: not _mode(bus).failsafe, clock, 10.0, "the latch cleared")
            world.teleport(world.scenario.start)
            await clock.sleep(5.0)  # the estimator finds the vessel at the start again
            world.rc.set(switch=SwitchPosition.HIGH)
            await wait_for(lambda: _mode(bus).mode is Mode.AUTO, clock, 10.0, "AUTO")
            world.compass.silent = True
            await _garbage(world.compass.device, 3.0)
            await wait_for(lambda: _mode(bus).failsafe == "compass_stale", clock, 10.0,
                           "the compass_stale failsafe")
            assert _mode(bus).mode is Mode.HOLD
            compass = next(d for d in bus["health"].latest.value.drivers if d.name == "compass")
            assert compass.checksum_errors + compass.resyncs > 0, compass
            world.compass.silent = False
            world.rc.set(switch=SwitchPosition.LOW)
            await wait_for(lambda: not _mode(bus).failsafe, clock, 10.0, "the latch cleared")
        finally:
            events.close()
            gcs.close()
