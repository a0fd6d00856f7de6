"""Kill -9 at random points, then restart: `usv daemon` on the SITL twins, --rounds times (50).

The plant and its twins run in this process at real time; ``usv daemon`` runs as its own
process on their ports (MAVLink on loopback, systemd notifications on a socket). Each round
starts the daemon, waits for the planner, and kills it with SIGKILL at a random point of one
of four kinds, in turn:

* planning: 0-1.5 s after the RC switch selects AUTO (the planner worker is solving);
* flying: 2-20 s after thrust starts (learner updates after each maneuver, log writes);
* mission end: 0-0.3 s after the mode leaves AUTO at the end of a mission (the posterior
  computed and the learned model saved);
* upload: after a random number of the items of a MAVLink fence upload.

Then it checks what the issue asks: the restarted daemon comes up in HOLD (every HEARTBEAT
for 2 s, with the RC switch still in AUTO for the rounds that killed it there); the learned
model file is the one before the kill or a complete newer one (one more mission), never a
mix, and the restarted daemon loads it; the newest MCAP files (the killed one's) read up
to within 1 s of the kill; no worker process of the killed daemon is left 10 s after it;
no temporary file of an interrupted model write is left in the state directory. Prints
each round's line and the counts. Exit code 1 if any check failed.
Run by hand: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/kill_restart.py
[--rounds 50] [--seed 0]``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from algorithms.model import load_vessel
from algorithms.scenario import load_scenario
from daemon.model_store import MODEL_FILE
from drivers.rc import SwitchPosition
from tools.sitl import (
    HarnessTimeoutError,
    ScaledClock,
    SitlWorld,
    sitl_config,
    vessel_ref,
    wait_for,
)

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "eccbaw.toml"
KINDS = ("planning", "flying", "mission end", "upload")
HOLD, AUTO = 4, 10  # ArduPilot Rover custom modes
MODEL_LOADED = re.compile(r"started: model after ([0-9]+) missions")


def process_tree(pid: int) -> list[int]:
    """Every descendant of ``pid``."""
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            children = (task / "children").read_text().split()
        except OSError:
            continue
        for child in map(int, children):
            out += [child, *process_tree(child)]
    return out


def alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie does not)."""
    try:
        return "State:\tZ" not in Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False


class Notifications:
    """The NOTIFY_SOCKET end: what the daemon tells systemd."""

    def __init__(self, path: Path) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.setblocking(False)
        self.path = path
        self.text = ""

    def poll(self) -> str:
        while True:
            try:
                self.text += self.sock.recv(4096).decode() + "\n"
            except BlockingIOError:
                return self.text


class Gcs:
    """A mavutil ground station on the daemon's MAVLink port, polled without blocking."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)

    async def recv(self, kind: str, timeout: float) -> object | None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(type=kind, blocking=False)
            if msg is not None:
                return msg
            await asyncio.sleep(0.002)
        return None

    def drain(self) -> None:
        while self.conn.recv_msg() is not None:
            pass


def model_state(state_dir: Path) -> tuple[bytes | None, int | None]:
    """The model file's bytes and its mission count (None, None if absent; count None if it
    does not parse)."""
    path = state_dir / MODEL_FILE
    if not path.exists():
        return None, None
    data = path.read_bytes()
    try:
        return data, int(json.loads(data)["missions"])
    except (ValueError, KeyError, TypeError):
        return data, None


def last_log_time_s(log_dir: Path) -> float | None:
    """Wall time (s) of the last message readable in the two newest MCAP files (the newest
    may have been opened, by a mode change, too shortly before the kill to hold a chunk)."""
    files = sorted(log_dir.glob("*.mcap"), key=lambda f: f.stat().st_mtime_ns)
    last = None
    for path in files[-2:]:
        with open(path, "rb") as f:
            try:
                for _, _, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                    last = message.log_time if last is None else max(last, message.log_time)
            except McapError:
                pass
    return None if last is None else last / 1e9


class Rounds:
    """The world, the daemon's config and one round after another."""

    def __init__(self, tmp: Path, seed: int) -> None:
        scenario = load_scenario(SCENARIO)
        (tmp / "dev").mkdir()
        self.world = SitlWorld(scenario, load_vessel(vessel_ref(SCENARIO)).limits, tmp / "dev",
                               ScaledClock(1.0))
        self.out = tmp / "out"
        self.config = sitl_config(self.world, SCENARIO, self.out)
        self.tmp = tmp
        self.rng = np.random.default_rng(seed)
        self.gcs = Gcs(self.world.telemetry.mavlink_port)
        self.failures: Counter[str] = Counter()
        self.kinds: Counter[str] = Counter()

    def start(self, k: int) -> tuple[subprocess.Popen, Notifications, Path]:
        path = self.tmp / f"notify{k}"
        notify = Notifications(path)
        stderr = self.tmp / f"stderr{k}.txt"
        env = {**os.environ, "NOTIFY_SOCKET": str(path), "PYTHONPATH": str(ROOT)}
        proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "daemon", "--config",
                                 str(self.config)], env=env, cwd=ROOT,
                                stdout=subprocess.DEVNULL, stderr=open(stderr, "wb"))  # noqa: SIM115
        return proc, notify, stderr

    async def came_up_in_hold(self, notify: Notifications) -> bool:
        """READY=1, then every HEARTBEAT for 2 s in HOLD and disarmed."""
        await wait_for(lambda: "READY=1" in notify.poll(), self.world.clock, 60.0, "READY=1")
        self.gcs.drain()
        seen, deadline = 0, time.monotonic() + 2.0
        while time.monotonic() < deadline:
            hb = await self.gcs.recv("HEARTBEAT", deadline - time.monotonic())
            if hb is None:
                break
            seen += 1
            if hb.custom_mode != HOLD or hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
                return False
        return seen > 0

    async def arm_and_auto(self, notify: Notifications) -> None:
        world = self.world
        await wait_for(lambda: "STATUS=planner ready" in notify.poll(), world.clock, 300.0,
                       "the planner")
        world.rc.set(switch=SwitchPosition.LOW, throttle=0.0, azimuth=1.0)
        await world.clock.sleep(2.5)
        world.rc.set(azimuth=0.0)
        world.rc.set(switch=SwitchPosition.HIGH)

    async def kill_point(self, kind: str, notify: Notifications) -> None:
        """Wait for the random point of ``kind`` at which to kill."""
        world, rng = self.world, self.rng
        if kind == "upload":
            await wait_for(lambda: "STATUS=planner ready" in notify.poll(), world.clock, 300.0,
                           "the planner")
            await self.upload_part(int(rng.integers(1, 20)))
            return
        await self.arm_and_auto(notify)
        if kind == "planning":
            await world.clock.sleep(float(rng.uniform(0.0, 1.5)))
            return
        await wait_for(lambda: world.pwm.inputs() is not None
                       and abs(world.pwm.inputs().throttle) > 0.05, world.clock, 120.0,
                       "thrust in AUTO")
        if kind == "flying":
            await world.clock.sleep(float(rng.uniform(2.0, 20.0)))
            return
        self.gcs.drain()
        while True:  # the mission's end: the mode leaves AUTO
            hb = await self.gcs.recv("HEARTBEAT", 200.0)
            if hb is None or hb.custom_mode != AUTO:
                break
        await world.clock.sleep(float(rng.uniform(0.0, 0.3)))

    async def upload_part(self, items: int) -> None:
        """Start a 20-vertex fence upload and answer ``items`` of the daemon's requests."""
        mav = self.gcs.conn.mav
        n = 20
        vertices = [(6.0 + 0.3 * np.cos(2 * np.pi * i / n), 3.0 + 0.3 * np.sin(2 * np.pi * i / n))
                    for i in range(n)]
        mav.mission_count_send(1, 1, n, mavlink.MAV_MISSION_TYPE_FENCE)
        for _ in range(items):
            req = await self.gcs.recv("MISSION_REQUEST_INT", 5.0)
            if req is None:
                return
            x, y = vertices[req.seq]
            mav.mission_item_int_send(
                1, 1, req.seq, mavlink.MAV_FRAME_LOCAL_NED,
                mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, 0, 1, n, 0, 0, 0,
                round(x * 1e4), round(-y * 1e4), 0.0, mavlink.MAV_MISSION_TYPE_FENCE)

    async def round(self, k: int, kind: str, proc, notify) -> tuple:
        """Kill at a point of ``kind``, restart, check; the restarted daemon and a line."""
        state_dir, log_dir = self.out / "state", self.out / "log"
        before, before_n = model_state(state_dir)
        missed = ""
        try:
            await self.kill_point(kind, notify)
        except HarnessTimeoutError as exc:  # killed where it waited instead
            stderr = (self.tmp / f"stderr{k}.txt").read_text(errors="replace").splitlines()
            missed = f" (point missed: {exc}; daemon's last line: {stderr[-1:]})"
            kind = "missed"
        workers = process_tree(proc.pid)
        proc.send_signal(signal.SIGKILL)
        killed_at = time.time()
        proc.wait()
        problems: dict[str, str] = {}
        last = last_log_time_s(log_dir)
        if last is None or killed_at - last > 1.0:
            problems["log"] = f"log lost {'all' if last is None else f'{killed_at - last:.2f} s'}"
        after, after_n = model_state(state_dir)
        if after != before and (after_n is None or after_n != (before_n or 0) + 1):
            problems["model"] = f"model file {before_n} -> {after_n} missions (a mix?)"
        deadline = time.monotonic() + 10.0
        while any(alive(p) for p in workers) and time.monotonic() < deadline:
            await asyncio.sleep(0.1)
        left = [p for p in workers if alive(p)]
        if left:
            problems["workers"] = f"{len(left)} worker(s) left"
        proc, notify, stderr = self.start(k + 1)
        if not await self.came_up_in_hold(notify):
            problems["hold"] = "not in HOLD after the restart"
        loaded = MODEL_LOADED.search(stderr.read_text(errors="replace"))
        if after_n is not None and (loaded is None or int(loaded.group(1)) != after_n):
            problems["loaded"] = (f"restarted with {loaded and loaded.group(1)} missions, "
                                  f"file {after_n}")
        tmp_files = list(state_dir.glob(".*.tmp"))
        if tmp_files:
            problems["tmp"] = f"{len(tmp_files)} temporary file(s) in the state directory"
        self.failures.update(problems.keys())
        self.kinds[kind] += 1
        line = (f"round {k:>2} {kind:<11}: model {before_n} -> {after_n} missions, "
                f"{'ok' if not problems else '; '.join(problems.values())}{missed}")
        self.world.rc.set(switch=SwitchPosition.LOW, throttle=0.0, azimuth=0.0)
        self.world.teleport(self.world.scenario.start)
        return proc, notify, line


async def run(rounds: int, seed: int) -> int:
    with tempfile.TemporaryDirectory(prefix="usv-kill-") as tmp:
        r = Rounds(Path(tmp), seed)
        world_task = asyncio.create_task(r.world.run())
        proc, notify, _ = r.start(0)
        try:
            await r.came_up_in_hold(notify)
            for k in range(rounds):
                proc, notify, line = await r.round(k, KINDS[k % len(KINDS)], proc, notify)
                print(line, flush=True)
        finally:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            world_task.cancel()
            await asyncio.gather(world_task, return_exceptions=True)
            for device in (r.world.positioning.device, r.world.compass.device,
                           r.world.rc.device):
                device.unplug()
    print(f"== kill -9 x {rounds}: " + ", ".join(f"{n} {k}" for k, n in r.kinds.items()))
    failed = sum(r.failures.values())
    print(f"checks failed: {failed}" + (" (" + ", ".join(
        f"{n} x {what}" for what, n in r.failures.most_common()) + ")" if failed else ""))
    return 1 if failed else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    return asyncio.run(run(args.rounds, args.seed))


if __name__ == "__main__":
    sys.exit(main())
