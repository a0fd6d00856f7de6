"""State over zenoh to another process: loss, latency and queryable round trips.

A vehicle process (the telemetry tests' boat with its ZenohLink) publishes
``usv/<id>/state`` at the control rate; this process subscribes for ``--seconds`` (60),
counts what arrived against what the stamps say was sent, and measures publish-to-receive
latency (both sides use CLOCK_MONOTONIC) and the first-reply time of every queryable.
Run by hand: ``.venv/bin/python benchmarks/zenoh_state_rate.py [--seconds 60] [--rate 10]``.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import zenoh

from daemon.messages import VehicleState
from daemon.schemas import decode
from daemon.zenoh_link import session_config

BOAT = Path(__file__).resolve().parents[1] / "tests" / "daemon" / "telemetry_boat.py"


def main() -> int:
    """Run the vehicle, subscribe, print loss and latency; exit code 1 if loss >= 1%."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--rate", type=float, default=10.0, help="control rate (Hz)")
    args = parser.parse_args()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    boat = subprocess.Popen(
        [sys.executable, str(BOAT), "--ids", "bench", "--listen", f"tcp/127.0.0.1:{port}",
         "--rate", str(args.rate)],
        stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    stamps: list[int] = []
    latencies: list[int] = []
    queries: dict[str, list[float]] = {}

    def on_state(sample: zenoh.Sample) -> None:
        t_ns = decode(VehicleState, sample.payload.to_bytes()).t_ns
        latencies.append(time.monotonic_ns() - t_ns)
        stamps.append(t_ns)

    try:
        assert boat.stdout is not None and boat.stdout.readline().strip() == "ready"
        conf = session_config("peer", (), (f"tcp/127.0.0.1:{port}",), False)
        with zenoh.open(conf) as session:
            session.declare_subscriber("usv/bench/state", on_state)
            deadline = time.monotonic() + args.seconds
            while time.monotonic() < deadline:
                for key in ("status", "params", "model", "plan"):
                    t0 = time.perf_counter()
                    reply = session.get(f"usv/bench/{key}", timeout=2.0).recv()
                    assert reply.ok is not None
                    queries.setdefault(key, []).append(time.perf_counter() - t0)
                time.sleep(1.0)
    finally:
        boat.send_signal(signal.SIGTERM)
        boat.wait(timeout=10)
    expected = round((stamps[-1] - stamps[0]) / 1e9 * args.rate) + 1
    loss = 1.0 - len(stamps) / expected
    lat_ms = np.array(latencies[1:]) / 1e6
    print(f"state at {args.rate:g} Hz for {args.seconds:g} s: {len(stamps)} of {expected} "
          f"received, loss {100 * loss:.2f}%")
    print(f"latency ms: p50 {np.percentile(lat_ms, 50):.3f}  p99 {np.percentile(lat_ms, 99):.3f}"
          f"  max {lat_ms.max():.3f}")
    for key, times in queries.items():
        ms = np.array(times) * 1e3
        print(f"query {key:7s} first reply ms: p50 {np.median(ms):.2f}  max {ms.max():.2f}  "
              f"({len(ms)} queries)")
    return 0 if loss < 0.01 else 1


if __name__ == "__main__":
    sys.exit(main())
