"""The MCAP recorder: segments per mission, Foxglove-readable schemas, SIGTERM and kill -9."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader, make_reader
from telemetry_boat import Boat

from daemon.bus import Bus
from daemon.cli import main as usv
from daemon.messages import TOPICS, Mission
from daemon.recorder import Recorder, RecorderConfig
from daemon.schemas import decode
from daemon.vehicle_commands import Arm, CommandChannel, SetMission, StartMission

BOAT = Path(__file__).with_name("telemetry_boat.py")


async def _fly_one_mission(log_dir: Path) -> list[Path]:
    bus = Bus()
    commands = CommandChannel()
    boat = Boat(bus, commands, rate_hz=20.0)
    recorder = Recorder(bus, RecorderConfig(log_dir, "usv9"))
    tasks = [asyncio.create_task(boat.run()), asyncio.create_task(recorder.run())]
    await asyncio.sleep(0.5)
    mission = Mission((1.0, 0.5), 0.2, source="test")
    bus.topic("mission", Mission).publish(mission)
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
async def test_one_file_per_mission_with_json_schemas_foxglove_reads(tmp_path) -> None:
    files = await _fly_one_mission(tmp_path)
    assert [f.name.rsplit("-", 1)[1] for f in files] == ["idle.mcap", "mission.mcap",
                                                         "idle.mcap"]
    for path in files:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            assert summary is not None
            for schema in summary.schemas.values():
                assert schema.encoding == "jsonschema"
                assert json.loads(schema.data)["type"] == "object"
            assert {c.message_encoding for c in summary.channels.values()} == {"json"}
            for _, channel, message in reader.iter_messages():
                decode(TOPICS[channel.topic], message.data)  # each payload matches its type
    with open(files[1], "rb") as f:
        reader = make_reader(f)
        topics = {c.topic for c in reader.get_summary().channels.values()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert topics >= {"state", "mode", "actuator", "health", "events", "mission", "plan",
                      "progress", "model"}
    assert metadata["usv"]["kind"] == "mission" and metadata["usv.end"]["reason"] == "mode HOLD"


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
