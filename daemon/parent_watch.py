"""The daemon's spawned workers end with it, even when it is killed with SIGKILL.

A worker busy in a plan or a learning step does not read its pipe, so it would not see the
daemon's end until its job is done; a thread that watches the parent's pid ends it at once.
"""

from __future__ import annotations

import os
import threading
import time

POLL_S = 0.5


def exit_with_parent() -> None:
    """Worker initializer: end this process within POLL_S of the daemon's death."""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(POLL_S)
        os._exit(0)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()
