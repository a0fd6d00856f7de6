"""`usv daemon` as its own process on the SITL twins: systemd notify, SIGTERM mid-mission,
kill -9 and a restart that comes up in HOLD with the persisted model."""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from algorithms.model import PARAM_INDEX, load_vessel
from algorithms.scenario import load_scenario
from daemon.model_store import StoredModel, save_model
from drivers.rc import SwitchPosition
from tools.sitl import ScaledClock, SitlWorld, sitl_config, vessel_ref, wait_for

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "scenarios" / "eccbaw.toml"
USV = [sys.executable, "-m", "tools.cli"]


class Notifications:
    """The NOTIFY_SOCKET end: collects what the daemon tells systemd."""

    def __init__(self, path: Path) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.setblocking(False)
        self.path = path
        self.lines: list[str] = []

    def poll(self) -> list[str]:
        while True:
            try:
                self.lines += self.sock.recv(4096).decode().splitlines()
            except BlockingIOError:
                return self.lines


def _start(config: Path, notify: Notifications, tmp: Path) -> subprocess.Popen:
    env = {**os.environ, "NOTIFY_SOCKET": str(notify.path), "WATCHDOG_USEC": "2000000",
           "PYTHONPATH": str(ROOT)}
    env.pop("WATCHDOG_PID", None)
    return subprocess.Popen([*USV, "daemon", "--config", str(config)], env=env, cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=open(tmp / "stderr.txt", "ab"))


async def _world(tmp: Path):
    scenario = load_scenario(SCENARIO)
    (tmp / "dev").mkdir(exist_ok=True)
    world = SitlWorld(scenario, load_vessel(vessel_ref(SCENARIO)).limits, tmp / "dev",
                      ScaledClock(1.0))
    return world


async def _arm_and_drive(world, proc, notify) -> None:
    clock = world.clock
    await wait_for(lambda: "READY=1" in notify.poll(), clock, 20.0, "READY=1")
    await wait_for(lambda: "STATUS=planner ready" in notify.poll(), clock, 120.0,
                   "the planner ready (AUTO is refused until then)")
    world.rc.set(switch=SwitchPosition.LOW, throttle=0.0, azimuth=1.0)
    await clock.sleep(2.5)
    world.rc.set(azimuth=0.0)
    world.rc.set(switch=SwitchPosition.HIGH)
    await wait_for(lambda: world.pwm.inputs() is not None
                   and abs(world.pwm.inputs().throttle) > 0.05, clock, 30.0, "thrust in AUTO")
    assert proc.poll() is None


def _cleanup(world, task) -> None:
    task.cancel()
    for device in (world.positioning.device, world.compass.device, world.rc.device):
        device.unplug()


@pytest.mark.asyncio
async def test_sigterm_mid_mission_stops_the_thruster_and_finishes_the_log(tmp_path):
    world = await _world(tmp_path)
    config = sitl_config(world, SCENARIO, tmp_path / "out")
    notify = Notifications(tmp_path / "notify")
    task = asyncio.create_task(world.run())
    proc = _start(config, notify, tmp_path)
    try:
        await _arm_and_drive(world, proc, notify)
        await wait_for(lambda: "WATCHDOG=1" in notify.poll(), world.clock, 5.0, "a watchdog ping")
        proc.send_signal(signal.SIGTERM)
        await wait_for(lambda: proc.poll() is not None, world.clock, 15.0, "the daemon to exit")
        assert proc.returncode == 0
        await world.clock.sleep(0.1)
        world.pwm.poll()
        assert world.pwm.inputs().throttle == 0.0  # neutral pulses left on the ESC
        assert "STOPPING=1" in notify.poll()
        logs = sorted((tmp_path / "out" / "log").glob("*.mcap"))
        assert logs
        with open(logs[-1], "rb") as f:  # finished: the indexed reader needs the footer
            topics = {ch.topic for _, ch, _ in make_reader(f).iter_messages()}
        assert "events" in topics
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        _cleanup(world, task)


@pytest.mark.asyncio
async def test_kill_9_then_restart_resumes_in_hold_with_the_persisted_model(tmp_path):
    world = await _world(tmp_path)
    out = tmp_path / "out"
    config = sitl_config(world, SCENARIO, out)
    vessel = load_vessel("icebreaker")
    beta = vessel.beta.copy()
    beta[PARAM_INDEX["b3"]] = -0.0611
    cov = np.zeros((10, 10))
    cov[PARAM_INDEX["b3"], PARAM_INDEX["b3"]] = 1e-5
    save_model(out / "state", StoredModel(vessel.name, beta, cov, 3, np.ones((3, 3))))
    notify = Notifications(tmp_path / "notify")
    task = asyncio.create_task(world.run())
    proc = _start(config, notify, tmp_path)
    try:
        await _arm_and_drive(world, proc, notify)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        notify.lines.clear()
        # the switch is still in AUTO: the restarted daemon must not drive off
        proc = _start(config, notify, tmp_path)
        await wait_for(lambda: "READY=1" in notify.poll(), world.clock, 20.0, "READY=1")
        for _ in range(30):
            await world.clock.sleep(0.1)
            inputs = world.pwm.inputs()
            assert inputs is None or inputs.throttle == 0.0
        assert proc.poll() is None
        stderr = (tmp_path / "stderr.txt").read_text()
        assert stderr.count("model after 3 missions") == 2
        assert "mode HOLD -> AUTO" not in stderr.split("model after 3 missions")[-1]
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        _cleanup(world, task)
