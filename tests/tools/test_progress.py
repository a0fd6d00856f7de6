"""Long CLI work shows progress on a terminal and stays quiet in a pipe: the commands run
as real processes with their output on a pseudo-terminal, then on pipes."""

from __future__ import annotations

import fcntl
import os
import struct
import subprocess
import sys
import termios
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
ECCBAW = str(ROOT / "scenarios" / "eccbaw.toml")
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}


def on_a_terminal(*args: str) -> str:
    """What `usv ARGS` writes to a pseudo-terminal (stdout and stderr both on it)."""
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))  # 120 columns
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", *args], cwd=ROOT, env=ENV,
                            stdin=subprocess.DEVNULL, stdout=slave, stderr=slave)
    os.close(slave)
    chunks = []
    try:
        while True:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # EIO: the child closed the terminal
                break
            if not chunk:
                break
            chunks.append(chunk)
    finally:
        os.close(master)
        assert proc.wait(timeout=120) == 0, b"".join(chunks)
    return b"".join(chunks).decode(errors="replace")


def in_a_pipe(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tools.cli", *args], cwd=ROOT, env=ENV,
                          capture_output=True, text=True, timeout=120, check=True)


def test_usv_mc_shows_a_bar_on_a_terminal_and_nothing_extra_in_a_pipe():
    args = ("mc", ECCBAW, "--plan", "eccbaw", "--runs", "300")
    shown = on_a_terminal(*args)
    assert "300 runs, plan time:" in shown and "%|" in shown, shown
    piped = in_a_pipe(*args)
    assert piped.stderr == "" and "plan time" not in piped.stdout and "\r" not in piped.stdout
    assert piped.stdout.startswith("plan ec5c5b5aw(4.5,-1): 300 runs in ")


def test_the_planner_warm_up_and_usv_learn_show_progress_on_a_terminal():
    shown = on_a_terminal("plan", ECCBAW)
    assert "loading the planner's compiled kernels (the first run compiles them" in shown
    assert "plan ec" in shown and "predicted Phit" in shown  # whatever the plan
    shown = on_a_terminal("learn", ECCBAW, "--plan", "eccbaw", "--missions", "1")
    assert "missions flown:" in shown and "Mission Motion plan" in shown, shown
