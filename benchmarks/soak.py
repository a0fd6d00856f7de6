"""Soak: `usv sitl` looping missions for an hour of wall time at --speed 4, sampled each minute.

A ``usv sitl scenarios/eccbaw.toml --missions 100000 --speed 4`` subprocess flies mission
after mission (the harness carries the vessel back to the start between them); this process
listens on its zenoh link and, once a minute, samples:

* the resident set (RSS, from /proc) of every process of the run: the harness with the
  daemon in it, the planner worker, the learner worker;
* the control loop's wake-up lateness p99 and its overrun count (its ``health``);
* zenoh state loss: ``state`` messages received against the control rate times the
  minute's simulated seconds (the daemon publishes one per tick);
* the log directory's size and file count (the recorder rotates files and keeps a budget).

It prints one row per minute, then the missions flown and their outcomes, the RSS growth
of each process from minute 10 to the end (the bar: under 5 %), lateness p99 and overruns
per 10 minutes, the state loss and the log volume per minute. Exit code 1 if the run
ended early or a process grew by 5 % or more.
Run by hand: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/soak.py [--minutes 60]``.
"""

from __future__ import annotations

import argparse
import contextlib
import re
import sys
import tempfile
import threading
import time
from pathlib import Path

import zenoh

from daemon.messages import Health
from daemon.schemas import decode
from daemon.zenoh_link import session_config
from tools.sitl_process import SitlProcess, sitl_processes

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "eccbaw.toml"
VEHICLE = "soak"
SPEED = 4.0
RATE_HZ = 10.0
GROWTH_BAR = 0.05
SETTLE_MIN = 10
OUTCOME = re.compile(r"outcome +(reached the goal|did NOT reach the goal)")


def process_tree(pid: int) -> list[int]:
    """``pid`` and every descendant (from /proc/<pid>/task/*/children)."""
    out = [pid]
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            children = (task / "children").read_text().split()
        except OSError:
            continue
        for child in map(int, children):
            out += process_tree(child)
    return out


def role(pid: int) -> str:
    """Which process of the run ``pid`` is: harness+daemon, planner, learner or other."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        maps = Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return "gone"
    if "tools.cli" in argv:
        return "harness+daemon"
    if "resource_tracker" in argv:
        return "resource tracker"
    return "planner worker" if "numba" in maps else "learner worker"  # numba: the planner only


def rss_mb(pid: int) -> float:
    """Resident set of ``pid`` in MB (0 if it is gone)."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return 0.0
    return int(re.search(r"^VmRSS:\s+(\d+)", text, re.M).group(1)) / 1024


def log_usage(log_dir: Path) -> tuple[float, int]:
    """MB and number of files in the log directory."""
    files = list(log_dir.glob("*.mcap")) if log_dir.exists() else []
    size = 0
    for f in files:
        with contextlib.suppress(OSError):  # deleted by the budget meanwhile
            size += f.stat().st_size
    return size / 2**20, len(files)


class Listener:
    """The daemon's ``health`` and a count of its ``state`` messages, from zenoh."""

    def __init__(self, session: zenoh.Session) -> None:
        self.lock = threading.Lock()
        self.states = 0
        self.health: Health | None = None
        session.declare_subscriber(f"usv/{VEHICLE}/state", self._state)
        session.declare_subscriber(f"usv/{VEHICLE}/health", self._health)

    def _state(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.states += 1

    def _health(self, sample: zenoh.Sample) -> None:
        health = decode(Health, sample.payload.to_bytes())
        with self.lock:
            self.health = health


def main() -> int:
    """Start the run, sample each minute, report."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=int, default=60)
    parser.add_argument("--speed", type=float, default=SPEED,
                        help=f"simulated time per wall second (default {SPEED:g})")
    args = parser.parse_args()
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="usv-soak-") as tmp, sitl_processes() as procs:
        out = Path(tmp) / "out"
        sitl = SitlProcess([str(SCENARIO), "--missions", "100000", "--speed", f"{args.speed:g}",
                            "--rate", f"{RATE_HZ:g}", "--vehicle-id", VEHICLE, "--fresh",
                            "--out", str(out)], Path(tmp) / "sitl.out")
        procs.append(sitl)
        sitl.wait_for(r"usv gcs --connect", time.monotonic() + 120.0)
        conf = session_config("peer", (), (sitl.zenoh_endpoint,), False)
        with zenoh.open(conf) as session:
            listener = Listener(session)
            start = time.monotonic()
            last_t, last_states = start, 0
            print(f"== soak: usv sitl {SCENARIO.name} at --speed {args.speed:g} for "
                  f"{args.minutes} min wall", flush=True)
            print(f"{'min':>4} {'missions':>8} {'p99 ms':>7} {'overruns':>8} {'state loss':>10} "
                  f"{'log MB':>7} {'files':>5}  RSS MB per process", flush=True)
            for minute in range(1, args.minutes + 1):
                time.sleep(max(0.0, start + 60.0 * minute - time.monotonic()))
                if sitl.proc.poll() is not None:
                    tail = "\n  ".join(sitl.text().splitlines()[-12:])
                    print(f"usv sitl exited ({sitl.proc.returncode}) after {minute - 1} min; "
                          f"its last lines:\n  {tail}")
                    break
                now = time.monotonic()
                with listener.lock:
                    states, health = listener.states, listener.health
                expected = (now - last_t) * args.speed * RATE_HZ
                loss = 1.0 - (states - last_states) / expected
                last_t, last_states = now, states
                rss = {}
                for pid in process_tree(sitl.proc.pid):
                    rss.setdefault(role(pid), 0.0)
                    rss[role(pid)] += rss_mb(pid)
                size, files = log_usage(out / "log")
                missions = len(OUTCOME.findall(sitl.text()))
                row = {"minute": minute, "missions": missions, "rss": rss, "log_mb": size,
                       "files": files, "loss": loss,
                       "p99": health.loop_jitter_p99_ms if health else float("nan"),
                       "overruns": health.loop_overruns if health else 0}
                rows.append(row)
                procs_text = ", ".join(f"{k} {v:.0f}" for k, v in sorted(rss.items()))
                print(f"{minute:>4} {missions:>8} {row['p99']:>7.2f} {row['overruns']:>8} "
                      f"{100 * loss:>9.2f}% {size:>7.1f} {files:>5}  {procs_text}", flush=True)
        text = sitl.text()
        kept = Path(tempfile.gettempdir()) / "usv-soak-sitl.out"
        kept.write_text(text, encoding="utf-8")
        print(f"usv sitl's output: {kept}")
    return report(rows, text, args.minutes, args.speed)


def report(rows: list[dict], text: str, minutes: int, speed: float) -> int:
    """The summary lines; the exit code."""
    outcomes = OUTCOME.findall(text)
    reached = sum(o == "reached the goal" for o in outcomes)
    print(f"missions: {len(outcomes)} flown, {reached} reached the goal")
    crashes = re.findall(r"CRITICAL usv: \[supervisor\] task (\S+) ([^;]*);", text)
    print(f"task crashes: {len(crashes)}" + "".join(f"\n  {t}: {why}" for t, why in crashes[:5]))
    ok = len(rows) == minutes
    if len(rows) > SETTLE_MIN:
        base, end = rows[SETTLE_MIN - 1]["rss"], rows[-1]["rss"]
        for name in sorted(set(base) & set(end)):
            growth = end[name] / base[name] - 1.0 if base[name] else 0.0
            ok &= growth < GROWTH_BAR
            print(f"RSS {name}: {base[name]:.1f} MB at minute {SETTLE_MIN}, {end[name]:.1f} MB "
                  f"at minute {rows[-1]['minute']}: {100 * growth:+.2f}% "
                  f"(bar {100 * GROWTH_BAR:.0f}%)")
    for k in range(0, len(rows), 10):
        block = rows[k:k + 10]
        before = rows[k - 1]["overruns"] if k else 0
        print(f"minutes {block[0]['minute']:>2}-{block[-1]['minute']:>2}: loop lateness p99 "
              f"max {max(r['p99'] for r in block):.2f} ms, "
              f"{block[-1]['overruns'] - before} overruns, zenoh state loss "
              f"{100 * sum(r['loss'] for r in block) / len(block):.2f}%")
    if rows:
        per_min = rows[-1]["log_mb"] / len(rows)
        print(f"log: {rows[-1]['log_mb']:.1f} MB in {rows[-1]['files']} files after "
              f"{len(rows)} min ({per_min:.2f} MB per wall minute at --speed {speed:g})")
    print(f"{'meets' if ok else 'does NOT meet'} the bar: the hour flown, every process's RSS "
          f"growth after minute {SETTLE_MIN} under {100 * GROWTH_BAR:.0f}%")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
