"""The MCAP recorder: segments per mission, Foxglove-readable schemas, SIGTERM and kill -9."""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from foxglove_log import read_checked
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader, make_reader
from telemetry_boat import Boat

import daemon.recorder
from daemon.app import declare_topics
from daemon.bus import Bus
from daemon.foxglove_view import STANDARD_TOPICS
from daemon.mavlink_streams import Origin
from daemon.messages import (
    Event,
    Mission,
    MissionResult,
    Mode,
    ModeState,
    Obstacle,
    Severity,
    VehicleState,
)
from daemon.recorder import Recorder, RecorderConfig
from daemon.vehicle_commands import Arm, CommandChannel, SetMission, StartMission
from tools.cli import main as usv

BOAT = Path(__file__).with_name("telemetry_boat.py")


async def _fly_one_mission(log_dir: Path, origin: Origin | None = None) -> list[Path]:
    bus = Bus()
    commands = CommandChannel()
    boat = Boat(bus, commands, rate_hz=20.0)
    recorder = Recorder(bus, RecorderConfig(log_dir, "usv9", origin=origin))
    tasks = [asyncio.create_task(boat.run()), asyncio.create_task(recorder.run())]
    await asyncio.sleep(0.5)
    mission = Mission((1.0, 0.5), 0.2, (Obstacle(((0.5, -0.5), (0.8, -0.5), (0.8, -0.2))),),
                      source="test")
    bus.topic("mission", Mission).publish(mission)
    bus.topic("events", Event).publish(Event(bus.clock.now_ns(), Severity.WARNING, "test",
                                             "a warning"))
    for command in (SetMission(mission), Arm(True), StartMission()):
        assert (await commands.submit(command)).accepted
    while boat.mode.mode.value == "AUTO":
        await asyncio.sleep(0.05)
    await asyncio.sleep(0.5)
    for task in tasks:
        task.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
    return recorder.files


@pytest.mark.asyncio
async def test_one_file_per_mission_with_json_and_foxglove_schemas(tmp_path) -> None:
    origin = Origin(63.43, 10.39)
    files = await _fly_one_mission(tmp_path, origin)
    assert [f.name.rsplit("-", 1)[1] for f in files] == ["idle.mcap", "mission.mcap",
                                                         "idle.mcap"]
    for path in files:
        read_checked(path)  # each channel the project's JSON schema or Foxglove's own
    with open(files[1], "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert set(topics) >= {"state", "mode", "actuator", "health", "events", "mission", "plan",
                           "progress", "model"}
    assert {t: topics[t] for t in STANDARD_TOPICS} == {
        t: cls.get_schema().name for t, cls in STANDARD_TOPICS.items()}
    assert metadata["usv"]["kind"] == "mission" and metadata["usv.end"]["reason"] == "mode HOLD"

    log = read_checked(files[1])
    assert len(log["/usv/fix"]) == len(log["state"]) == len(log["/tf"]) == len(log["/usv/pose"])
    for fix, state in zip(log["/usv/fix"], log["state"], strict=True):
        X, Y, psi = state["pose"]
        lat, lon = origin.to_global(X, -Y)  # world to NED: x = X, y = -Y
        assert (fix.latitude, fix.longitude) == pytest.approx((lat, lon), abs=1e-9)
        assert fix.heading == pytest.approx(-psi % (2 * math.pi), abs=1e-9)
    tf, pose = log["/tf"][-1], log["/usv/pose"][-1].pose
    X, Y, psi = log["state"][-1]["pose"]
    assert (tf.parent_frame_id, tf.child_frame_id) == ("world", "usv")
    assert (tf.translation.x, tf.translation.y, pose.position.x) == pytest.approx((X, Y, X))
    assert 2 * math.atan2(tf.rotation.z, tf.rotation.w) == pytest.approx(psi)
    chart = {e.id: e for e in log["/usv/chart"][-1].entities}
    (outline,) = chart["obstacles"].lines
    assert [(p.x, p.y) for p in outline.points] == [(0.5, -0.5), (0.8, -0.5), (0.8, -0.2)]
    (circle,) = chart["goal"].cylinders
    assert (circle.pose.position.x, circle.pose.position.y, circle.size.x) == (1.0, 0.5, 0.4)
    plan = {e.id: e for e in log["/usv/plan"][-1].entities}
    (path,) = plan["plan"].lines
    assert [(p.x, p.y) for p in path.points][1] == (1.0, 0.5)
    (band,) = plan["envelope"].triangles
    assert len(band.points) == 6  # one quad between the path's two points
    assert ("boat", "goal reached", 2) in {(m.name, m.message, m.level) for m in log["/usv/log"]}
    idle = read_checked(files[0])["/usv/log"]  # levels: 2 INFO, 3 WARNING (foxglove.Log)
    assert ("test", "a warning", 3) in {(m.name, m.message, m.level) for m in idle}
    geo = json.loads(log["/usv/map"][-1].geojson)
    kinds = sorted(f["geometry"]["type"] for f in geo["features"])
    assert kinds == ["LineString", "Point", "Polygon"]


@pytest.mark.asyncio
async def test_usv_log_summary_and_plot(tmp_path, capsys) -> None:
    files = await _fly_one_mission(tmp_path / "logs")
    assert usv(["log", "summary", *map(str, files)]) == 0
    out = capsys.readouterr().out
    assert "usv9 mission 2" in out and "goal (1.00, 0.50)" in out
    assert "outcome: mode HOLD" in out and "model after 2 missions: a11=0" in out
    png = tmp_path / "mission.png"
    assert usv(["log", "plot", str(files[1]), "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    assert usv(["log", "summary", str(png)]) == 2


def _start_recording_boat(log_dir: Path) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, str(BOAT), "--ids", "usv1", "--mcap", str(log_dir), "--rate", "20",
         "--listen", "tcp/127.0.0.1:0"],
        stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    return proc


def test_a_killed_recorder_loses_at_most_a_second(tmp_path) -> None:
    proc = _start_recording_boat(tmp_path)
    try:
        time.sleep(3.0)
        killed_at = time.time_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    (path,) = tmp_path.glob("*.mcap")
    with open(path, "rb") as f, pytest.raises(McapError):
        list(make_reader(f).iter_messages())  # no footer: the indexed reader gives up
    states = []
    with open(path, "rb") as f:
        try:
            for _, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                if channel.topic == "state":
                    states.append(message.log_time)
        except EndOfFile:
            pass
    assert len(states) >= 40
    assert (killed_at - states[-1]) / 1e9 < 1.0


def test_sigterm_finishes_the_file(tmp_path) -> None:
    proc = _start_recording_boat(tmp_path)
    try:
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    (path,) = tmp_path.glob("*.mcap")
    with open(path, "rb") as f:
        reader = make_reader(f)
        stats = reader.get_summary().statistics
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert stats.message_count > 20
    assert metadata["usv.end"] == {"reason": "recorder stopped"}


@pytest.mark.asyncio
async def test_summary_gives_each_mission_its_own_outcome_after_a_kill(tmp_path, capsys) -> None:
    """Two missions; the second file copied while open (what kill -9 leaves on disk) starts
    with mission 1's result, the latest value of that topic, which is not its outcome."""
    bus = Bus()
    declare_topics(bus)
    recorder = Recorder(bus, RecorderConfig(tmp_path / "logs", "usv9", flush_period_s=0.05))
    task = asyncio.create_task(recorder.run())
    await asyncio.sleep(0.05)

    def mode(m: Mode, armed: bool = True) -> None:
        bus["mode"].publish(ModeState(bus.clock.now_ns(), m, armed))

    async def ticks(n: int) -> None:
        for _ in range(n):
            bus["state"].publish(VehicleState(bus.clock.now_ns(), (0.0, 0.0, 0.0), (0, 0, 0)))
            await asyncio.sleep(0.01)

    mode(Mode.AUTO)
    await ticks(5)
    bus["mission_result"].publish(MissionResult(bus.clock.now_ns(), 1, True, 0.12, 42.0,
                                                reason="inside the goal tolerance"))
    await ticks(5)
    mode(Mode.HOLD)
    await ticks(5)
    mode(Mode.AUTO)  # mission 2, killed before it ends
    await ticks(20)
    await asyncio.sleep(0.2)  # flushed at least once since the last tick
    first, second = (p for p in recorder.files if p.name.endswith("-mission.mcap"))
    killed = tmp_path / "killed-mission.mcap"
    killed.write_bytes(second.read_bytes())
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)

    assert usv(["log", "summary", str(first), str(killed), str(second)]) == 0
    out = capsys.readouterr().out.split("\n  outcome: ")
    assert out[1].startswith("goal reached (inside the goal tolerance), 0.12 m from the goal "
                             "after 42.0 s")
    assert "(recovered: no footer)" in out[1]  # the header line of the killed file
    assert out[2].startswith("ended without an outcome (log recovered)\n")
    assert out[3].startswith("recorder stopped")


async def _record_states(recorder: Recorder, bus: Bus, seconds: float) -> asyncio.Task:
    """Run ``recorder`` while 20 states a second (with a 2 kB covariance-like payload each,
    so files fill quickly) are published; the recorder's task, still running."""
    task = asyncio.create_task(recorder.run())
    for _ in range(round(seconds / 0.01)):
        pose = tuple(float(x) for x in np.random.default_rng().normal(size=3))
        bus["state"].publish(VehicleState(bus.clock.now_ns(), pose, (0.0, 0.0, 0.0),
                                          tuple(np.random.default_rng().normal(size=36))))
        await asyncio.sleep(0.01)
    return task


@pytest.mark.asyncio
async def test_files_rotate_and_the_oldest_go_to_keep_the_budget(tmp_path) -> None:
    bus = Bus()
    declare_topics(bus)
    log_dir = tmp_path / "logs"
    log_dir.mkdir()
    other = log_dir / "usv8-20000101T000000Z-1-idle.mcap"  # another vehicle's: not ours to delete
    other.write_bytes(b"x" * 50_000)
    earlier = log_dir / "usv9-20000101T000000Z-7-idle.mcap"  # an earlier run's: deleted first
    earlier.write_bytes(b"x" * 10_000)
    config = RecorderConfig(log_dir, "usv9", flush_period_s=0.05, chunk_size=4096,
                            file_max_bytes=20_000, budget_bytes=100_000)
    recorder = Recorder(bus, config)
    keep_to_budget = recorder._keep_to_budget

    def after_a_clock_step() -> None:  # the file just finished looks a day old
        if len(recorder.files) > 1:
            os.utime(recorder.files[-2], (0, 0))
        keep_to_budget()

    recorder._keep_to_budget = after_a_clock_step
    task = await _record_states(recorder, bus, 3.0)
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)
    kept = [f for f in recorder.files if f.exists()]
    assert len(recorder.files) >= 6  # rotated several times
    assert set(log_dir.glob("usv9-*.mcap")) == set(kept)
    assert 0 < len(kept) < len(recorder.files)
    assert kept == recorder.files[-len(kept):]  # the oldest went first
    assert sum(f.stat().st_size for f in kept) <= 1.1 * config.budget_bytes  # + one flush
    assert other.exists() and not earlier.exists()
    for path in kept[:-1]:
        with open(path, "rb") as f:
            reader = make_reader(f)
            metadata = {m.name: m.metadata for m in reader.iter_metadata()}
            assert metadata["usv.end"] == {"reason": "rotated: file size limit"}
            assert reader.get_summary().statistics.message_count > 0
            assert metadata["usv"]["kind"] == "idle"


@pytest.mark.asyncio
async def test_a_full_disk_stops_the_log_with_one_critical_event(tmp_path, monkeypatch) -> None:
    """Files opened on /dev/full: the kernel's ENOSPC on the first flush."""
    def full_disk(path: Path, mode: str):
        return open("/dev/full", mode)

    monkeypatch.setattr(daemon.recorder, "open", full_disk, raising=False)
    bus = Bus()
    declare_topics(bus)
    events = bus["events"].subscribe(64)
    recorder = Recorder(bus, RecorderConfig(tmp_path, "usv9", flush_period_s=0.05))
    task = await _record_states(recorder, bus, 1.0)
    assert not task.done()  # the recorder still drains the bus, and nothing raised
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)
    texts = []
    while (item := events.get_nowait()) is not None:
        texts.append((item.value.severity, item.value.text))
    assert texts == [(Severity.CRITICAL, "flight log stopped: No space left on device writing "
                      f"{recorder.files[0]}; control goes on without it")]
    assert recorder.stopped is not None and len(recorder.files) == 1
