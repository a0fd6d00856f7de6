"""Control-loop timing of `usv daemon` while plans are computed and the log records.

The daemon runs as its own process (real time) on the SITL twins; this process runs the
plant and the twins, arms, selects AUTO (a plan is computed in the worker while the loop
ticks), and re-enters AUTO every 12 s so planning overlaps flight. Reported: wake-up
lateness of the loop's periods (p50, p99, max: the jitter against its absolute deadlines),
overruns, the daemon's CPU share and resident memory (and its worker processes'). The
numbers come from the daemon's own LoopTiming messages in its MCAP log and from /proc.
``--foxglove`` runs it twice, without and then with the Foxglove live view serving one
viewer that reads every channel and one that stopped reading, and prints the ratios.

    .venv/bin/python benchmarks/control_loop_timing.py [--seconds 40] [--rate 10] [--foxglove]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

from mcap.reader import make_reader

from algorithms.model import load_vessel
from algorithms.scenario import load_scenario
from drivers.rc import SwitchPosition
from tools.sitl import ScaledClock, SitlWorld, sitl_config, vessel_ref

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "eccbaw.toml"
TICKS = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def rss_mb(pid: int) -> float:
    """Resident memory of a process in MB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


def children(pid: int) -> list[int]:
    """Direct child processes (the planner and learner workers)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(stat[1]) == pid:
                out.append(int(entry.name))
    return out


async def viewer(port: int, reads: bool) -> None:
    """A Foxglove WebSocket client subscribed to every channel; reading, or stalled (a small
    receive buffer it never empties)."""
    import websockets

    while True:  # until the daemon's server is up
        sock = socket.socket()
        if not reads:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        try:
            sock.connect(("127.0.0.1", port))
            break
        except OSError:
            sock.close()
            await asyncio.sleep(0.1)
    async with websockets.connect(f"ws://127.0.0.1:{port}", sock=sock, close_timeout=0.5,
                                  subprotocols=["foxglove.sdk.v1"]) as ws:
        while True:
            frame = await ws.recv()
            if isinstance(frame, str) and json.loads(frame)["op"] == "advertise":
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": c["id"], "channelId": c["id"]} for c in json.loads(frame)["channels"]]}))
                if not reads:
                    await asyncio.Event().wait()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def bench(seconds: float, rate: float, foxglove: bool = False) -> dict:
    scenario = load_scenario(SCENARIO)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "dev").mkdir()
        world = SitlWorld(scenario, load_vessel(vessel_ref(SCENARIO)).limits, tmp / "dev",
                          ScaledClock(1.0))
        port = free_port()
        extra = f"\n[foxglove]\nenabled = true\nport = {port}\n" if foxglove else ""
        config = sitl_config(world, SCENARIO, tmp / "out", control_rate_hz=rate, extra=extra)
        task = asyncio.create_task(world.run())
        viewers = [asyncio.create_task(viewer(port, reads)) for reads in (True, False)
                   if foxglove]
        proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "daemon", "--config",
                                 str(config), "--log-level", "WARNING"], cwd=ROOT,
                                env={**os.environ, "PYTHONPATH": str(ROOT)},
                                stderr=subprocess.DEVNULL)
        try:
            await asyncio.sleep(4.0)
            world.rc.set(switch=SwitchPosition.LOW, throttle=0.0, azimuth=1.0)
            await asyncio.sleep(2.0)
            world.rc.set(azimuth=0.0)
            cpu0, rss_max, plans = cpu_s(proc.pid), 0.0, 0
            t = 0.0
            while t < seconds:
                if t % 12.0 < 1e-9:
                    world.rc.set(switch=SwitchPosition.LOW)
                    await asyncio.sleep(0.5)
                    world.rc.set(switch=SwitchPosition.HIGH)
                    plans += 1
                await asyncio.sleep(1.0)
                t += 1.0
                rss_max = max(rss_max, rss_mb(proc.pid))
            cpu = cpu_s(proc.pid) - cpu0
            workers = {p: rss_mb(p) for p in children(proc.pid)}
            proc.send_signal(signal.SIGTERM)
            proc.wait(20)
        finally:
            if proc.poll() is None:
                proc.kill()
            for t in (task, *viewers):
                t.cancel()
            await asyncio.gather(task, *viewers, return_exceptions=True)
            for device in (world.positioning.device, world.compass.device, world.rc.device):
                device.unplug()
        timing = None
        for path in sorted((tmp / "out" / "log").glob("*.mcap")):
            with open(path, "rb") as f:
                for _, _channel, message in make_reader(f).iter_messages(topics=["timing"]):
                    timing = json.loads(message.data)
        return {"rate_hz": rate, "seconds": seconds, "plans_requested": plans,
                "timing": timing, "cpu_share": cpu / (seconds + 0.5 * plans),
                "rss_mb_max": rss_max, "worker_rss_mb": workers}


def report(r: dict, what: str) -> None:
    """Print one run's numbers."""
    t = r["timing"]
    print(f"control loop at {r['rate_hz']:g} Hz for {r['seconds']:g} s, "
          f"{r['plans_requested']} plans computed meanwhile, MCAP log recording{what}")
    print(f"  ticks {t['ticks']}, overruns {t['overruns']}")
    print(f"  period lateness (jitter) p50 {t['late_p50_ms']:.3f} ms, p99 "
          f"{t['late_p99_ms']:.3f} ms, max {t['late_max_ms']:.3f} ms")
    print(f"  daemon CPU share {100 * r['cpu_share']:.1f} % of one core, RSS max "
          f"{r['rss_mb_max']:.0f} MB; workers RSS "
          + ", ".join(f"{v:.0f} MB" for v in r["worker_rss_mb"].values()))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=40.0)
    p.add_argument("--rate", type=float, default=10.0)
    p.add_argument("--foxglove", action="store_true",
                   help="also with the Foxglove live view and two viewers; print ratios")
    args = p.parse_args()
    base = asyncio.run(bench(args.seconds, args.rate))
    report(base, "")
    if args.foxglove:
        live = asyncio.run(bench(args.seconds, args.rate, foxglove=True))
        report(live, ", Foxglove live view to a reading and a stalled viewer")
        b, f = base["timing"], live["timing"]
        print(f"  ratio live/base: lateness p50 {f['late_p50_ms'] / b['late_p50_ms']:.2f}, "
              f"p99 {f['late_p99_ms'] / b['late_p99_ms']:.2f}, CPU share "
              f"{live['cpu_share'] / base['cpu_share']:.2f}, overruns {f['overruns']} vs "
              f"{b['overruns']}")


if __name__ == "__main__":
    main()
