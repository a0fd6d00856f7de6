"""Ten real SITL daemons (`usv sitl` processes, each with its own vehicle id) on one zenoh
network: one `usv gcs --once` shows them all, and a mission sent to one reaches only it.

The vehicles idle disarmed in HOLD (``--missions 0 --idle inf``) with the eccbaw mission of
their config; usv02..usv10 connect to usv01, and the ground station connects to usv01 only
(the others are found by zenoh's gossip). The mission sent is channel_turn's, so the one
vehicle that took it is told apart by its goal and source. About 30-40 s on 2 cores.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from daemon.telemetry_messages import VehicleStatus
from daemon.zenoh_link import session_config
from tools.ground_station import Fleet
from tools.sitl_process import SitlProcess, sitl_processes

ROOT = Path(__file__).resolve().parents[2]
IDS = [f"usv{k:02d}" for k in range(1, 11)]
SCENARIO = ROOT / "scenarios" / "eccbaw.toml"  # every vehicle's configured mission
SENT = ROOT / "scenarios" / "channel_turn.toml"  # goal (5.8, 2.5)
TARGET = "usv04"
START_TIMEOUT_S = 90.0  # ten daemons starting at once on 2 shared cores


def _gcs(endpoint: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "tools.cli", "gcs", "--connect", endpoint, "--timeout", "5",
         *args], capture_output=True, text=True, timeout=90, cwd=ROOT)


def _statuses(endpoint: str) -> dict[str, VehicleStatus]:
    fleet = Fleet()
    with zenoh.open(session_config("peer", (), (endpoint,), False)) as session:
        fleet.discover(session, 8.0)
    return fleet.snapshot()


@pytest.mark.slow
def test_one_gcs_sees_ten_sitl_daemons_and_a_mission_reaches_only_its_vehicle(tmp_path):
    with sitl_processes() as fleet:
        def start(vid: str, *extra: str) -> SitlProcess:
            p = SitlProcess([str(SCENARIO), "--missions", "0", "--idle", "inf", "--speed", "1",
                             "--vehicle-id", vid, "--out", str(tmp_path / vid), *extra],
                            tmp_path / f"{vid}.out")
            fleet.append(p)
            return p

        deadline = time.monotonic() + START_TIMEOUT_S
        first = start(IDS[0])
        first.wait_for(r"usv gcs --connect", deadline)
        hub = first.zenoh_endpoint
        for vid in IDS[1:]:
            start(vid, "--connect", hub)
        for p in fleet:
            p.wait_for(r"idle: in HOLD", deadline)
        assert [f"system {k}" in p.text() for k, p in enumerate(fleet, 1)] == [True] * 10

        shown = _gcs(hub, "--once")
        assert shown.returncode == 0, shown.stderr
        rows = [line.split() for line in shown.stdout.splitlines() if line.startswith("usv")]
        assert [r[0] for r in rows] == IDS, shown.stdout
        assert all(r[1:3] == ["HOLD", "no"] for r in rows), shown.stdout

        sent = _gcs(hub, "--vehicle", TARGET, "--send-mission", str(SENT))
        assert sent.returncode == 0, sent.stdout + sent.stderr
        assert f"{TARGET} mission: accepted" in sent.stdout

        statuses = _statuses(hub)
        assert sorted(statuses) == IDS
        missions = {vid: s.mission for vid, s in statuses.items()}
        assert missions[TARGET].goal == (5.8, 2.5) and missions[TARGET].source == "usv gcs"
        others = {vid: (m.goal, m.source) for vid, m in missions.items() if vid != TARGET}
        assert set(others.values()) == {((4.5, -1.0), missions[IDS[0]].source)}, others
        assert missions[IDS[0]].source != "usv gcs"

        for p in fleet:
            p.terminate()
        codes = [p.stop() for p in fleet]
    assert codes == [0] * 10, "\n".join(p.text() for p in fleet)
    assert all("stopped by a signal" in p.text() for p in fleet)
    for vid in IDS:  # each daemon finished its own log
        assert list((tmp_path / vid / "log").glob("*-idle.mcap")), vid
