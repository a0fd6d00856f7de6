"""State over zenoh to another process: loss, latency and queryable round trips.

A vehicle in another process publishes ``usv/<id>/state`` at the control rate, one per
tick stamped with it: by default the telemetry tests' boat with its ZenohLink; with
``--sitl`` the real daemon, a ``usv sitl --speed 1`` subprocess flying one mission of the
scenario and then holding (planning, driving and HOLD all in the window), whose control
loop publishes the estimator's latest fused estimate predicted to each tick; ``--both``
runs one after the other. This process subscribes for ``--seconds`` (60) from the first
state received and counts what arrived against the control ticks (the stamps expected at
``--rate`` over the span, and the ticks missing from the gaps in the stamp sequence); for
the daemon it also cross-checks against the state messages of its own MCAP log (what it
published) and reports the rate of its per-measurement ``estimate``. It measures
publish-to-receive latency (at speed 1 both sides use CLOCK_MONOTONIC) and, once a
second, the first-reply time of every queryable: status, params, model, plan, and cmd/**
(an unknown command, refused without side effects). An error reply ("no plan yet")
counts as an answer. Exit code 1 if loss >= 1% (against the ticks, or against the log),
a query went unanswered or a first reply took 100 ms or more.
Run by hand: ``.venv/bin/python benchmarks/zenoh_state_rate.py [--sitl | --both]
[--seconds 60] [--rate 10]``.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from daemon.flight_log import read_log
from daemon.messages import VehicleState
from daemon.schemas import decode
from daemon.zenoh_link import session_config
from tools.sitl_process import SitlProcess, sitl_processes

ROOT = Path(__file__).resolve().parents[1]
BOAT = ROOT / "tests" / "daemon" / "telemetry_boat.py"
SCENARIO = ROOT / "scenarios" / "eccbaw.toml"
QUERIES = ("status", "params", "model", "plan", "cmd/benchmark-probe")
QUERY_LIMIT_MS = 100.0
SITL_START_S = 60.0


@dataclass
class Measured:
    """What the subscriber saw."""

    stamps: list[int] = field(default_factory=list)
    latencies_ns: list[int] = field(default_factory=list)
    queries: dict[str, list[float]] = field(default_factory=dict)
    errors: dict[str, int] = field(default_factory=dict)
    unanswered: dict[str, int] = field(default_factory=dict)


def measure(endpoint: str, vehicle: str, seconds: float, alive) -> Measured:
    """Subscribe to ``vehicle``'s state for ``seconds`` from its first sample, querying
    every queryable once a second; ``alive()`` false ends it early."""
    m = Measured()

    def on_state(sample: zenoh.Sample) -> None:
        t_ns = decode(VehicleState, sample.payload.to_bytes()).t_ns
        m.latencies_ns.append(time.monotonic_ns() - t_ns)
        m.stamps.append(t_ns)

    with zenoh.open(session_config("peer", (), (endpoint,), False)) as session:
        session.declare_subscriber(f"usv/{vehicle}/state", on_state)
        wait_until = time.monotonic() + 30.0
        while not m.stamps and time.monotonic() < wait_until and alive():
            time.sleep(0.01)
        if not m.stamps:
            raise RuntimeError(f"no state from {vehicle} on {endpoint}")
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and alive():
            for key in QUERIES:
                t0 = time.perf_counter()
                reply = next(iter(session.get(f"usv/{vehicle}/{key}", timeout=2.0)), None)
                dt = time.perf_counter() - t0
                name = key.split("/")[0] + ("/**" if "/" in key else "")
                if reply is None:
                    m.unanswered[name] = m.unanswered.get(name, 0) + 1
                    continue
                m.queries.setdefault(name, []).append(dt)
                if reply.ok is None:
                    m.errors[name] = m.errors.get(name, 0) + 1
            time.sleep(max(0.0, min(1.0, deadline - time.monotonic())))
    return m


def report(title: str, m: Measured, rate: float, published: list[int] | None = None,
           estimates: list[int] | None = None) -> bool:
    """Print the results; True if they meet the issue's bar. Loss is counted against the
    control ticks at ``rate``; ``published``: the state stamps the vehicle logged (its
    MCAP), cross-checked too; ``estimates``: its ``estimate`` stamps, whose rate is shown."""
    stamps = np.array(sorted(set(m.stamps)))
    span_s = (stamps[-1] - stamps[0]) / 1e9
    gaps = np.diff(stamps) / 1e9
    print(f"== {title}")
    expected = round(span_s * rate) + 1
    loss = 1.0 - len(stamps) / expected
    missed = int(np.sum(np.maximum(np.round(gaps * rate) - 1, 0)))
    print(f"state at {rate:g} Hz for {span_s:.1f} s: {len(stamps)} of {expected} control ticks "
          f"received, loss {100 * loss:.2f}% (stamp gaps: {missed} ticks missing; median "
          f"{1e3 * np.median(gaps):.1f} ms, min {1e3 * gaps.min():.1f}, largest "
          f"{1e3 * gaps.max():.1f} ms)")
    if published is not None:
        window = {t for t in published if stamps[0] <= t <= stamps[-1]}
        lost = window - set(stamps.tolist())
        log_loss = len(lost) / max(len(window), 1)
        loss = max(loss, log_loss)
        print(f"  cross-check: {len(window) - len(lost)} of the {len(window)} states the daemon "
              f"logged (its MCAP) received, loss {100 * log_loss:.2f}%")
    if estimates is not None:
        fused = [t for t in estimates if stamps[0] <= t <= stamps[-1]]
        print(f"  its estimator's estimate (per fused measurement, bus and MCAP only): "
              f"{len(fused) / span_s:.2f} Hz")
    lat_ms = np.array(m.latencies_ns[1:]) / 1e6
    print(f"latency ms: p50 {np.percentile(lat_ms, 50):.3f}  p99 {np.percentile(lat_ms, 99):.3f}"
          f"  max {lat_ms.max():.3f}")
    worst = 0.0
    for key in (k.split("/")[0] + ("/**" if "/" in k else "") for k in QUERIES):
        ms = np.array(m.queries.get(key, [np.nan])) * 1e3
        worst = max(worst, float(np.nanmax(ms)) if np.isfinite(ms).any() else np.inf)
        notes = []
        if m.errors.get(key):
            notes.append(f"{m.errors[key]} error replies")
        if m.unanswered.get(key):
            notes.append(f"{m.unanswered[key]} UNANSWERED")
        note = f", {', '.join(notes)}" if notes else ""
        print(f"query {key:7s} first reply ms: p50 {np.nanmedian(ms):.2f}  max "
              f"{np.nanmax(ms):.2f}  ({len(m.queries.get(key, []))} queries{note})")
    ok = loss < 0.01 and not m.unanswered and worst < QUERY_LIMIT_MS
    verdict = "meets" if ok else "does NOT meet"
    print(f"{verdict} the bar: loss < 1%, every first reply < {QUERY_LIMIT_MS:g} ms "
          f"(worst {worst:.1f} ms)", flush=True)
    return ok


def run_boat(seconds: float, rate: float) -> bool:
    """The telemetry tests' boat in another process."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    boat = subprocess.Popen(
        [sys.executable, str(BOAT), "--ids", "bench", "--listen", f"tcp/127.0.0.1:{port}",
         "--rate", str(rate)], start_new_session=True,
        stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        assert boat.stdout is not None and boat.stdout.readline().strip() == "ready"
        m = measure(f"tcp/127.0.0.1:{port}", "bench", seconds, lambda: boat.poll() is None)
    finally:
        os.killpg(boat.pid, signal.SIGTERM)
        try:
            boat.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(boat.pid, signal.SIGKILL)
            boat.wait()
    return report("telemetry_boat (in-test vehicle)", m, rate)


def run_sitl(seconds: float, rate: float) -> bool:
    """The real daemon: `usv sitl --speed 1` flying one mission, then holding."""
    with tempfile.TemporaryDirectory(prefix="usv-bench-") as tmp:
        with sitl_processes() as procs:
            sitl = SitlProcess([str(SCENARIO), "--missions", "1", "--speed", "1", "--rate",
                                str(rate), "--idle", str(seconds + 60), "--vehicle-id", "bench",
                                "--fresh", "--out", str(Path(tmp) / "out")],
                               Path(tmp) / "sitl.out")
            procs.append(sitl)
            sitl.wait_for(r"usv gcs --connect", time.monotonic() + SITL_START_S)
            m = measure(sitl.zenoh_endpoint, "bench", seconds, lambda: sitl.proc.poll() is None)
        flown = sitl.text()  # its mission summary, printed as it stopped
        logs = [read_log(f) for f in sorted((Path(tmp) / "out" / "log").glob("*.mcap"))]
    published = [msg["t_ns"] for log in logs for msg in log.topics.get("state", [])]
    estimates = [msg["t_ns"] for log in logs for msg in log.topics.get("estimate", [])]
    ok = report("usv sitl --speed 1 (the real daemon, one mission then HOLD)", m, rate,
                published, estimates)
    t0, t1 = min(m.stamps), max(m.stamps)
    modes, plans, alarms = [], set(), []
    for log in logs:
        for msg in log.topics.get("mode", []):
            if t0 <= msg["t_ns"] <= t1 and (not modes or modes[-1][1] != msg["mode"]):
                modes.append(((msg["t_ns"] - t0) / 1e9, msg["mode"]))
        # a file starts with the latest values: the same plan may be in two files
        plans |= {msg["t_ns"] for msg in log.topics.get("plan", []) if t0 <= msg["t_ns"] <= t1}
        alarms += [f"{(e['t_ns'] - t0) / 1e9:.1f} s {e['severity']} [{e['source']}] {e['text']}"
                   for e in log.topics.get("events", [])
                   if t0 <= e["t_ns"] <= t1 and e["severity"] != "INFO"]
    print("  in the window: modes " + " -> ".join(f"{mode} at {t:.1f} s" for t, mode in modes)
          + f"; {len(plans)} plan(s) published")
    for line in dict.fromkeys(alarms):  # the same message once (recorded in two files)
        print(f"  event at {line}")
    outcome = [line.strip() for line in flown.splitlines()
               if line.lstrip().startswith("outcome")]
    print("  " + (outcome[0] if outcome else "mission still running when the window ended"))
    return ok


def main() -> int:
    """Run the chosen vehicle(s); exit code 1 if a result misses the bar."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--sitl", action="store_true", help="the real daemon (usv sitl)")
    which.add_argument("--both", action="store_true", help="the boat, then usv sitl")
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--rate", type=float, default=10.0, help="control rate (Hz)")
    args = parser.parse_args()
    ok = True
    if not args.sitl:
        ok &= run_boat(args.seconds, args.rate)
    if args.sitl or args.both:
        ok &= run_sitl(args.seconds, args.rate)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
