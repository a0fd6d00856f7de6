"""Memory of the daemon on the boat: resident set of the daemon and each of its workers.

Starts ``usv daemon --config examples/usv.toml`` (the boat's configuration; its state and log
directories moved to a temporary directory, no plant or twins: the devices are missing and
retried) as the boat's systemd unit would, waits until the planner and learner workers are
up and warm, then prints each process's RSS, PSS (proportional set size: shared pages
split among the processes that map them, other programs' included) and USS (private pages)
from /proc, their totals, and what they take together: the physical pages any of them
has in memory, each counted once (from pagemap, as root), what they would take alone.
``--links`` also enables MAVLink and zenoh on loopback.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/memory.py [--links] [--settle 20]
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BUDGET_MB = 350.0


def children(pid: int) -> list[int]:
    """Every descendant of ``pid`` (from /proc/<pid>/task/*/children)."""
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        text = (task / "children").read_text() if (task / "children").exists() else ""
        for child in map(int, text.split()):
            out += [child, *children(child)]
    return out


def memory_kb(pid: int) -> tuple[int, int, int]:
    """(RSS, PSS, USS) of ``pid`` in kB from /proc/<pid>/smaps_rollup (USS: its private
    pages, which no other process maps)."""
    text = Path(f"/proc/{pid}/smaps_rollup").read_text()

    def field(name: str) -> int:
        return int(re.search(rf"^{name}:\s+(\d+)", text, re.M).group(1))

    return field("Rss"), field("Pss"), field("Private_Clean") + field("Private_Dirty")


def frames(pid: int) -> set[int]:
    """The physical page frames ``pid`` has in memory (from /proc/<pid>/pagemap: root only,
    an empty set otherwise): their union over the processes is what they take together."""
    out: set[int] = set()
    page = os.sysconf("SC_PAGE_SIZE")
    with open(f"/proc/{pid}/pagemap", "rb") as pagemap:
        for line in Path(f"/proc/{pid}/maps").read_text().splitlines():
            start, end = (int(x, 16) for x in line.split()[0].split("-"))
            pagemap.seek(start // page * 8)
            data = np.frombuffer(pagemap.read((end - start) // page * 8), dtype=np.uint64)
            present = data[(data >> np.uint64(63)) == 1] & np.uint64((1 << 55) - 1)
            out.update(present[present != 0].tolist())
    return out


def cmdline(pid: int) -> str:
    """The process's command line."""
    argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    return " ".join(a.decode(errors="replace") for a in argv if a)


def is_worker(pid: int) -> bool:
    """A spawned worker (planner or learner), not the resource tracker."""
    return "spawn_main" in cmdline(pid)


def name(pid: int) -> str:
    """What the process is."""
    text = cmdline(pid)
    if is_worker(pid):
        return "spawned worker (planner or learner)"
    if "resource_tracker" in text:
        return "multiprocessing resource tracker"
    return text[-60:]


def free_port(kind: int) -> int:
    """A loopback port nobody uses now."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def boat_config(tmp: Path, links: bool) -> Path:
    """examples/usv.toml with its state and log directories under ``tmp``."""
    text = (ROOT / "examples" / "usv.toml").read_text(encoding="utf-8")
    text = text.replace('"/var/lib/usv"', f'"{tmp / "state"}"')
    text = text.replace('"/var/log/usv"', f'"{tmp / "log"}"')
    if links:
        text = text.replace("enabled = false", "enabled = true")
        text = text.replace("127.0.0.1:14550", f"127.0.0.1:{free_port(socket.SOCK_DGRAM)}")
        text = text.replace("127.0.0.1:7447", f"127.0.0.1:{free_port(socket.SOCK_STREAM)}")
    path = tmp / "usv.toml"
    path.write_text(text, encoding="utf-8")
    return path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--links", action="store_true", help="enable MAVLink and zenoh")
    parser.add_argument("--settle", type=float, default=20.0,
                        help="seconds to wait after both workers are up (default 20)")
    args = parser.parse_args()
    usv = shutil.which("usv", path=str(ROOT / ".venv" / "bin")) or "usv"
    with tempfile.TemporaryDirectory(prefix="usv-memory-") as tmp:
        config = boat_config(Path(tmp), args.links)
        daemon = subprocess.Popen([usv, "daemon", "--config", str(config)], cwd=tmp,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                  env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
        try:
            deadline = time.monotonic() + 120.0
            while len([p for p in children(daemon.pid) if is_worker(p)]) < 2:
                if time.monotonic() > deadline or daemon.poll() is not None:
                    print(f"the daemon's workers did not start (rc {daemon.poll()})")
                    return 1
                time.sleep(0.5)
            time.sleep(args.settle)
            pids = [daemon.pid, *children(daemon.pid)]
            rows = [(pid, name(pid), *memory_kb(pid)) for pid in pids]
            together = set().union(*(frames(pid) for pid in pids))
        finally:
            daemon.send_signal(signal.SIGTERM)
            daemon.wait(timeout=30)
    print(f"{'pid':>8}  {'RSS MB':>7}  {'PSS MB':>7}  {'USS MB':>7}  process")
    for pid, what, rss, pss, uss in rows:
        print(f"{pid:>8}  {rss / 1024:7.1f}  {pss / 1024:7.1f}  {uss / 1024:7.1f}  {what}")
    rss_total, pss_total, uss_total = (sum(r[k] for r in rows) / 1024 for k in (2, 3, 4))
    print(f"{'total':>8}  {rss_total:7.1f}  {pss_total:7.1f}  {uss_total:7.1f}  ({len(rows)} "
          f"processes; budget {BUDGET_MB:g} MB: RSS {rss_total / BUDGET_MB:.2f}x, "
          f"PSS {pss_total / BUDGET_MB:.2f}x)")
    print("PSS also splits the pages they share with other programs on this machine")
    if together:
        union = len(together) * os.sysconf("SC_PAGE_SIZE") / 2**20
        print(f"together (each page in memory counted once, from pagemap): {union:.1f} MB, "
              f"{union / BUDGET_MB:.2f}x the budget")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
