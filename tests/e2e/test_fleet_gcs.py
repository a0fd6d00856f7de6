"""Ten vehicles on one zenoh network, one `usv gcs`: it shows them all and commands only one."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import zenoh

from daemon.telemetry_messages import VehicleStatus
from daemon.zenoh_link import session_config
from tools.ground_station import Fleet

ROOT = Path(__file__).resolve().parents[2]
BOAT = ROOT / "tests" / "daemon" / "telemetry_boat.py"
IDS = [f"boat{k}" for k in range(10)]


def _gcs(port: int, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "tools.cli", "gcs", "--connect", f"tcp/127.0.0.1:{port}", *args],
        capture_output=True, text=True, timeout=60, cwd=ROOT)


def _statuses(port: int) -> dict[str, VehicleStatus]:
    conf = session_config("peer", (), (f"tcp/127.0.0.1:{port}",), False)
    fleet = Fleet()
    with zenoh.open(conf) as session:
        fleet.discover(session, 5.0)
    return fleet.snapshot()


def test_one_gcs_sees_ten_vehicles_and_a_mission_reaches_only_its_vehicle() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    boats = subprocess.Popen(
        [sys.executable, str(BOAT), "--ids", ",".join(IDS), "--listen",
         f"tcp/127.0.0.1:{port}", "--settle", "2.0"],
        stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        assert boats.stdout is not None and boats.stdout.readline().strip() == "ready"
        shown = _gcs(port, "--once")
        assert shown.returncode == 0, shown.stderr
        rows = [line.split()[0] for line in shown.stdout.splitlines()
                if line.startswith("boat")]
        assert rows == IDS, shown.stdout

        sent = _gcs(port, "--vehicle", "boat3", "--send-mission",
                    str(ROOT / "scenarios" / "eccbaw.toml"), "--once")
        assert sent.returncode == 0, sent.stderr
        assert "boat3 mission: accepted" in sent.stdout
        statuses = _statuses(port)
        assert sorted(statuses) == IDS
        with_mission = [vid for vid, s in statuses.items() if s.mission is not None]
        assert with_mission == ["boat3"]
        assert statuses["boat3"].mission.goal == (4.5, -1.0)  # eccbaw.toml

        refused = _gcs(port, "--vehicle", "boat5", "--mode", "AUTO")
        assert refused.returncode == 1 and "boat5 mode: refused: no mission" in refused.stdout
        missing = _gcs(port, "--arm")
        assert missing.returncode == 2 and "commands need --vehicle ID" in missing.stderr
    finally:
        boats.send_signal(signal.SIGTERM)
        try:
            assert boats.wait(timeout=15) == 0
        finally:
            if boats.poll() is None:
                boats.kill()
                boats.wait()
