"""Flood: commands at a fixed rate on zenoh and on MAVLink from loopback against the real daemon.

A ``usv sitl --speed 1 --missions 0`` subprocess holds in HOLD (its daemon, plant and twins
running); this process sends ``--rate`` (1,000) commands a second on each link for
``--seconds`` (30): on zenoh ``cmd/mode`` HOLD, ``cmd/arm`` false, an unknown command and
a malformed mission in turn (queries with a reply callback); on MAVLink COMMAND_LONG
DO_SET_MODE HOLD and ARM_DISARM 0 in turn, counting the COMMAND_ACKs. None changes the
vehicle. It prints, per link, what was sent, accepted, refused (by reason) and never
answered (dropped), and the control loop's own wake-up lateness p99 (its ``health``, over
its last TIMING_WINDOW ticks: the control rate is chosen so that window is ``--seconds``)
over a quiet window before the flood and over the flood, their ratio, and the overruns it
counted in each.
Bar (issue 18): p99 lateness under 2 ms in the flood, no overrun, every command answered or
counted as dropped. Exit code 1 if it is missed.
Run by hand: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/flood.py [--rate 1000]
[--seconds 30]``.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import zenoh
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from daemon.control_loop import TIMING_WINDOW
from daemon.messages import Health, Mode
from daemon.schemas import decode, encode
from daemon.telemetry_messages import ArmRequest, CommandReply, ModeRequest
from daemon.zenoh_link import session_config
from tools.sitl_process import SitlProcess, sitl_processes

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "eccbaw.toml"
VEHICLE = "flood"
DRAIN_S = 6.0
LATE_P99_MS = 2.0
HOLD = 4  # ArduPilot Rover custom mode
MAVLINK_PORT = re.compile(r"MAVLink: a ground station on udpin:127\.0\.0\.1:([0-9]+)")


@dataclass
class Tally:
    """What one link's flood got back."""

    sent: int = 0
    accepted: int = 0
    refused: Counter[str] = field(default_factory=Counter)

    @property
    def answered(self) -> int:
        return self.accepted + sum(self.refused.values())

    def line(self, name: str) -> str:
        reasons = "; ".join(f"{n} x {r}" for r, n in self.refused.most_common(5))
        return (f"{name}: {self.sent} sent, {self.accepted} accepted, "
                f"{sum(self.refused.values())} refused ({reasons or 'none'}), "
                f"{self.sent - self.answered} never answered (dropped)")


def _reason(text: str) -> str:
    return re.sub(r"[0-9][0-9,.]*", "N", text)[:70]


def flood_zenoh(session: zenoh.Session, rate: float, seconds: float) -> Tally:
    """Send ``rate`` commands a second for ``seconds`` with reply callbacks."""
    tally, lock = Tally(), threading.Lock()
    payloads = [("mode", encode(ModeRequest(Mode.HOLD))), ("arm", encode(ArmRequest(False))),
                ("flood-probe", b""), ("mission", b"[" * 1000)]

    def on_reply(reply: zenoh.Reply) -> None:
        with lock:
            if reply.ok is None:
                tally.refused[_reason(reply.err.payload.to_string())] += 1
                return
            answer = decode(CommandReply, reply.ok.payload.to_bytes())
            if answer.accepted:
                tally.accepted += 1
            else:
                tally.refused[_reason(answer.reason)] += 1

    start = time.monotonic()
    while (elapsed := time.monotonic() - start) < seconds:
        while tally.sent < elapsed * rate:
            command, payload = payloads[tally.sent % len(payloads)]
            session.get(f"usv/{VEHICLE}/cmd/{command}", on_reply, payload=payload, timeout=5.0)
            tally.sent += 1
        time.sleep(0.002)
    return tally


def flood_mavlink(conn: mavutil.mavfile, rate: float, seconds: float) -> Tally:
    """Send ``rate`` COMMAND_LONGs a second for ``seconds`` and count the COMMAND_ACKs
    (then for DRAIN_S more)."""
    tally = Tally()
    results = {v: k for k, v in vars(mavlink).items() if k.startswith("MAV_RESULT_")}
    start = time.monotonic()
    while (elapsed := time.monotonic() - start) < seconds + DRAIN_S:
        while elapsed < seconds and tally.sent < elapsed * rate:
            if tally.sent % 2:
                conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                           0, 0, 0, 0, 0, 0, 0)
            else:
                conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                           mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, HOLD,
                                           0, 0, 0, 0, 0)
            tally.sent += 1
        while (msg := conn.recv_match(type="COMMAND_ACK", blocking=False)) is not None:
            if msg.result == mavlink.MAV_RESULT_ACCEPTED:
                tally.accepted += 1
            elif msg.result != mavlink.MAV_RESULT_IN_PROGRESS:
                tally.refused[results.get(msg.result, str(msg.result))] += 1
        time.sleep(0.002)
    return tally


def main() -> int:
    """Start the daemon, measure a quiet baseline, flood both links, report."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rate", type=float, default=1000.0, help="commands/s on each link")
    parser.add_argument("--seconds", type=float, default=30.0)
    args = parser.parse_args()
    rate_hz = TIMING_WINDOW / args.seconds  # the loop's p99 window is one flood long
    healths: list[Health] = []
    with tempfile.TemporaryDirectory(prefix="usv-flood-") as tmp, sitl_processes() as procs:
        sitl = SitlProcess([str(SCENARIO), "--missions", "0", "--speed", "1", "--rate",
                            f"{rate_hz:g}", "--idle", str(2 * args.seconds + DRAIN_S + 120),
                            "--vehicle-id",
                            VEHICLE, "--fresh", "--out", str(Path(tmp) / "out")],
                           Path(tmp) / "sitl.out")
        procs.append(sitl)
        sitl.wait_for(r"usv gcs --connect", time.monotonic() + 90.0)
        port = int(sitl.wait_for(MAVLINK_PORT.pattern, time.monotonic() + 5.0).group(1))
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
        if conn.wait_heartbeat(timeout=30) is None:
            raise RuntimeError("no MAVLink heartbeat from the daemon")
        conf = session_config("peer", (), (sitl.zenoh_endpoint,), False)
        with zenoh.open(conf) as session:
            session.declare_subscriber(f"usv/{VEHICLE}/health", lambda s: healths.append(
                decode(Health, s.payload.to_bytes())))
            while not healths:
                time.sleep(0.1)
            start = healths[-1]
            time.sleep(args.seconds)  # the quiet window
            quiet = healths[-1]
            result: dict[str, Tally] = {}
            mav = threading.Thread(target=lambda: result.__setitem__(
                "mavlink", flood_mavlink(conn, args.rate, args.seconds)))
            mav.start()
            result["zenoh"] = flood_zenoh(session, args.rate, args.seconds)
            flood = healths[-1]
            mav.join()
        conn.close()
    print(f"== flood: {args.rate:g} commands/s on each link for {args.seconds:g} s "
          f"(usv sitl --speed 1, HOLD, control at {rate_hz:g} Hz)")
    for name in ("zenoh", "mavlink"):
        print(result[name].line(name))
    for title, h, h0 in (("quiet", quiet, start), ("flood", flood, quiet)):
        print(f"loop, {title} {args.seconds:g} s: wake-up lateness p99 "
              f"{h.loop_jitter_p99_ms:.3f} ms, {h.loop_overruns - h0.loop_overruns} overruns")
    ratio = flood.loop_jitter_p99_ms / max(quiet.loop_jitter_p99_ms, 1e-3)
    print(f"p99 flood / quiet: {ratio:.2f}")
    counted = all(t.answered <= t.sent for t in result.values())
    ok = (flood.loop_jitter_p99_ms < LATE_P99_MS and flood.loop_overruns == quiet.loop_overruns
          and counted)
    print(f"{'meets' if ok else 'does NOT meet'} the bar: p99 < {LATE_P99_MS:g} ms, no overrun, "
          "every command answered or counted as dropped")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
