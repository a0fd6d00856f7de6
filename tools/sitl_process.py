"""`usv sitl` as a subprocess: started in a process group of its own, stopped on every path.

For tests and benchmarks that need the real SITL daemon in another process (zenoh across
processes, a fleet of SITL vehicles). :class:`SitlProcess` writes the command's output to
a file, :meth:`SitlProcess.wait_for` polls it for a line, :attr:`SitlProcess.zenoh_endpoint`
is the endpoint it printed, and :meth:`SitlProcess.stop` sends SIGTERM to its process group
(the daemon stops cleanly) and SIGKILL if it has not exited within the timeout.
:func:`sitl_processes` is a context manager that stops every one it started, however the
block exits.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENDPOINT = re.compile(r"usv gcs --connect (tcp/127\.0\.0\.1:[0-9]+)")


class SitlProcess:
    """One `usv sitl ARGS` in a new session (its pid is its process group id)."""

    def __init__(self, args: list[str], output: Path) -> None:
        self.output = Path(output)
        self.output.parent.mkdir(parents=True, exist_ok=True)
        self._terminated = False
        with open(self.output, "wb") as out:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "tools.cli", "sitl", *args], cwd=ROOT,
                stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def text(self) -> str:
        """What it printed so far."""
        return self.output.read_text(encoding="utf-8", errors="replace")

    def wait_for(self, pattern: str, deadline: float) -> re.Match[str]:
        """The first match of ``pattern`` in its output; TimeoutError at ``deadline``
        (time.monotonic()) and RuntimeError if it exited first."""
        while True:
            match = re.search(pattern, self.text())
            if match:
                return match
            if self.proc.poll() is not None:
                raise RuntimeError(f"usv sitl exited ({self.proc.returncode}) before printing "
                                   f"{pattern!r}:\n{self.text()}")
            if time.monotonic() > deadline:
                raise TimeoutError(f"usv sitl did not print {pattern!r} in time:\n{self.text()}")
            time.sleep(0.1)

    @property
    def zenoh_endpoint(self) -> str:
        """The zenoh endpoint it printed (wait for it first)."""
        match = ENDPOINT.search(self.text())
        if match is None:
            raise RuntimeError(f"usv sitl printed no zenoh endpoint:\n{self.text()}")
        return match.group(1)

    def terminate(self) -> None:
        """SIGTERM to its process group, once (no wait): a second one could land after
        the daemon stopped and its handler is gone, killing it mid-exit."""
        if self.proc.poll() is None and not self._terminated:
            self._terminated = True
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGTERM)

    def stop(self, timeout: float = 20.0) -> int:
        """SIGTERM (unless sent already), then SIGKILL to the group after ``timeout`` s;
        its exit code."""
        self.terminate()
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)
            return self.proc.wait()


@contextlib.contextmanager
def sitl_processes() -> Iterator[list[SitlProcess]]:
    """A list to append started SitlProcesses to; all are stopped on exit (SIGTERM to all
    first, so they stop in parallel; SIGKILL to any still running after 20 s)."""
    started: list[SitlProcess] = []
    try:
        yield started
    finally:
        for p in started:
            p.terminate()
        deadline = time.monotonic() + 20.0
        for p in started:
            p.stop(max(0.1, deadline - time.monotonic()))
