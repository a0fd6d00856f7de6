"""A spawned worker busy in a long job ends within a second of the daemon's kill -9
(``daemon.parent_watch``, used by the planner and learner workers)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

PARENT = """
import multiprocessing, sys, time
from daemon.parent_watch import exit_with_parent

def busy():
    exit_with_parent()
    time.sleep(60)  # a plan that does not read its pipe

if __name__ == "__main__":
    child = multiprocessing.get_context("spawn").Process(target=busy)
    child.start()
    print(child.pid, flush=True)
    time.sleep(60)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie waits for its reaper, but has ended
        return f.read().split(")")[-1].split()[0] != "Z"


def test_a_busy_worker_ends_when_the_daemon_is_killed(tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True,
                              cwd=os.getcwd())
    try:
        child = int(parent.stdout.readline())
        time.sleep(1.0)  # the child is up, busy in its job
        assert _alive(child)
        parent.send_signal(signal.SIGKILL)
        parent.wait(5)
        deadline = time.monotonic() + 5.0
        while _alive(child) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(child)
    finally:
        parent.kill()
        parent.wait(5)
