"""MAVProxy 1.8, typed at as its users do (a pseudo-terminal), against the real daemon.

Signed (``usv sitl --signing`` writes the key of the passphrase and the daemon signs): until
MAVProxy is given the passphrase (``signing key ...``) its commands are dropped; then mode
changes are acknowledged (RTL denied with the reason, AUTO once armed), ``wp load`` of a
QGC WPL 110 file with home takes the goal, ``wp list`` and ``fence list`` give back what
was loaded within 1e-7 deg (the chart's obstacle first, marked param2 = 1), ``fence
clear`` leaves the chart, ``param set`` takes a value in bounds and refuses one outside
them; MAVProxy never reports "fence breach". Unsigned, against the link on loopback: mode,
``wp load`` and ``param set`` work the same.
"""

from __future__ import annotations

import asyncio
import re
import sys
from pathlib import Path

import pexpect
import pytest

from daemon.mavlink_link import MavlinkConfig, write_signing_key
from daemon.messages import Mode
from daemon.parameters import ParameterStore
from drivers.rc import SwitchPosition
from tools.sitl import SITL_ORIGIN, sitl_daemon, wait_for

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "scenarios" / "eccbaw.toml"
MAVPROXY = Path(sys.executable).with_name("mavproxy.py")
PASSPHRASE = "sea-trial-2026"  # MAVProxy takes the first word
GOAL = (4.5, -1.0)
CHART = [(1.6, -1.1), (3.2, -1.1), (3.2, 1.0), (1.6, 1.0)]
EXTRA = [(2.0, 2.5), (2.6, 2.5), (2.6, 3.0), (2.0, 3.0)]
ITEM = re.compile(r"^(\d+) (\d+) (-?[\d.]+) (-?[\d.]+) [-\d.]+ p1=([-\d.]+) p2=([-\d.]+)", re.M)
sys.path.insert(0, str(ROOT / "tests" / "daemon"))
from loopback import free_udp_port  # noqa: E402
from mavlink_gcs import vehicle  # noqa: E402


def lat_lon(x: float, y: float) -> tuple[float, float]:
    return SITL_ORIGIN.to_global(x, -y)


def write_files(directory: Path) -> tuple[Path, Path]:
    """A QGC WPL 110 mission (home, then the goal) and fence (one exclusion polygon)."""
    home, goal = lat_lon(0.0, 0.0), lat_lon(*GOAL)
    mission = directory / "mission.txt"
    mission.write_text("QGC WPL 110\n"
                       f"0\t1\t0\t16\t0\t0\t0\t0\t{home[0]:.8f}\t{home[1]:.8f}\t0.0\t1\n"
                       f"1\t0\t3\t16\t0\t0.3\t0\t0\t{goal[0]:.8f}\t{goal[1]:.8f}\t0.0\t1\n")
    rows = [f"{k}\t0\t0\t5002\t4\t0\t0\t0\t{la:.8f}\t{lo:.8f}\t0\t1"
            for k, (la, lo) in enumerate(lat_lon(x, y) for x, y in EXTRA)]
    fence = directory / "fence.txt"
    fence.write_text("QGC WPL 110\n" + "\n".join(rows) + "\n")
    return mission, fence


class MavProxy:
    """mavproxy.py on a pseudo-terminal; ``type`` a line, wait for what it prints."""

    def __init__(self, port: int, cwd: Path) -> None:
        self.child = pexpect.spawn(str(MAVPROXY), [f"--master=udpin:127.0.0.1:{port}",
                                                   "--source-system=255"],
                                   cwd=str(cwd), encoding="utf-8", timeout=30)
        self.transcript = ""

    def expect(self, pattern: str, timeout: float = 30.0) -> str:
        self.child.expect([pattern], timeout=timeout)
        seen = self.child.before + self.child.after
        self.transcript += seen
        return seen

    def type(self, line: str, pattern: str, timeout: float = 30.0) -> str:
        self.child.sendline(line)
        return self.expect(pattern, timeout)

    def seen(self, pattern: str, timeout: float = 30.0) -> None:
        """Wait for ``pattern`` unless it was printed already."""
        if not re.search(pattern, self.transcript):
            self.expect(pattern, timeout)

    def silent(self, line: str, pattern: str, seconds: float) -> bool:
        """Whether ``pattern`` did NOT appear within ``seconds`` of typing ``line``."""
        self.child.sendline(line)
        index = self.child.expect([pattern, pexpect.TIMEOUT], timeout=seconds)
        self.transcript += self.child.before
        return index == 1

    def close(self) -> None:
        self.child.close(force=True)


def listed(text: str, command: int) -> list[tuple[float, float, float]]:
    """(lat, lon, param2) of each item of ``command`` in a ``wp list`` / ``fence list``."""
    return [(float(m[2]), float(m[3]), float(m[5])) for m in ITEM.findall(text)
            if int(m[0]) == command]


def close_to(points: list[tuple[float, float, float]], xy: list[tuple[float, float]]) -> bool:
    return len(points) == len(xy) and all(
        abs(la - ela) <= 1.0e-7 and abs(lo - elo) <= 1.0e-7
        for (la, lo, _), (ela, elo) in zip(points, (lat_lon(*p) for p in xy), strict=True))


@pytest.mark.asyncio
async def test_mavproxy_with_signing_commands_the_real_daemon(tmp_path) -> None:
    key_file = tmp_path / "mavlink-signing.key"
    write_signing_key(key_file, PASSPHRASE)
    mission_file, fence_file = write_files(tmp_path)
    async with sitl_daemon(SCENARIO, tmp_path, speed=2.0, signing_key_file=key_file) as (
            world, bus):
        world.rc.set(switch=SwitchPosition.LOW, throttle=0.0, azimuth=0.0)
        await wait_for(lambda: bus["state"].latest is not None, world.clock, 60.0, "a state")
        mp = await asyncio.to_thread(MavProxy, world.telemetry.mavlink_port, tmp_path)
        run = asyncio.to_thread
        try:
            await run(mp.expect, "online system 1")
            # without the key, its commands are dropped
            assert await run(mp.silent, "mode HOLD", "COMMAND_ACK", 4.0)
            await run(mp.type, f"signing key {PASSPHRASE}", "Setup signing key")
            await run(mp.type, "mode HOLD", "DO_SET_MODE: ACCEPTED")
            text = await run(mp.type, "mode RTL", "DO_SET_MODE: DENIED")
            assert "Command refused: RTL is not supported" in text  # the STATUSTEXT came first

            await run(mp.type, f"wp load {mission_file}", "TYPE_MISSION: ACCEPTED")
            assert bus["mission"].latest.value.goal == pytest.approx(GOAL, abs=0.01)
            text = await run(mp.type, "wp list", "Saved waypoints")
            assert close_to(listed(text, 16)[1:], [GOAL])  # item 0 is the boat's home
            await run(mp.type, f"fence load {fence_file}", "TYPE_FENCE: ACCEPTED")
            text = await run(mp.type, "fence list", "Saved fence items")
            items = listed(text, 5002)
            assert [p2 for _, _, p2 in items] == [1.0] * 4 + [0.0] * 4  # chart first
            assert close_to(items[:4], CHART) and close_to(items[4:], EXTRA)
            await run(mp.type, "fence clear", "TYPE_FENCE: ACCEPTED")
            assert len(bus["mission"].latest.value.obstacles) == 1  # the chart's stays
            text = await run(mp.type, "fence list", "Saved fence items")
            assert close_to(listed(text, 5002), CHART)

            await run(mp.seen, r"Received \d+ parameters", 60.0)
            await run(mp.type, "param set TRIM_DUR 6", "MAV>|HOLD>")
            await run(mp.type, "param show TRIM_DUR", r"TRIM_DUR\s+6\.0")  # the reply's
            text = await run(mp.type, "param set NOM_U 50", "Failed to set NOM_U[^\r\n]*")
            assert "0.15" in text

            await run(mp.type, "arm throttle", "ARM_DISARM: ACCEPTED")
            await run(mp.type, "mode AUTO", "DO_SET_MODE: ACCEPTED", 60.0)
            await run(mp.seen, "Mode AUTO")  # the heartbeat may come before the ACK
            await run(mp.type, "mode HOLD", "DO_SET_MODE: ACCEPTED")
            await wait_for(lambda: bus["mode"].latest.value.mode is Mode.HOLD, world.clock,
                           5.0, "HOLD")
        finally:
            await run(mp.close)
            print(mp.transcript + mp.child.before)  # shown if the test fails
    assert "fence breach" not in mp.transcript


@pytest.mark.asyncio
async def test_mavproxy_unsigned_sets_mode_loads_a_mission_and_a_parameter(tmp_path) -> None:
    port = free_udp_port()
    mission_file, _ = write_files(tmp_path)
    config = MavlinkConfig(url=f"udpout:127.0.0.1:{port}", origin=SITL_ORIGIN)
    store = ParameterStore(tmp_path)
    async with vehicle(config, store) as (_, boat):
        run = asyncio.to_thread
        mp = await run(MavProxy, port, tmp_path)
        try:
            await run(mp.expect, "online system 1")
            await run(mp.type, "mode HOLD", "DO_SET_MODE: ACCEPTED")
            await run(mp.type, f"wp load {mission_file}", "TYPE_MISSION: ACCEPTED")
            assert boat.missions[-1].goal == pytest.approx(GOAL, abs=0.01)
            await run(mp.seen, r"Received \d+ parameters", 60.0)
            await run(mp.type, "param set TRIM_DUR 7", "MAV>|HOLD>")
            await run(mp.type, "param show TRIM_DUR", r"TRIM_DUR\s+7\.0")
            assert store["TRIM_DUR"] == 7.0
        finally:
            await run(mp.close)
