"""Progress on a terminal, silence in a pipe: tqdm bars and status lines on stderr.

Both show only when stderr is a terminal (tqdm's ``disable=None``), so a piped or logged
run prints exactly what it printed before, and clear themselves when done (``leave``
false). A :func:`status` line is for work that cannot report how far it is (loading or
compiling the planner's kernels, waiting for a plan): it shows the elapsed time, ticked
by a thread while the caller blocks.
"""

from __future__ import annotations

import contextlib
import math
import sys
import threading
from collections.abc import Callable, Iterator

from tqdm import tqdm

TICK_S = 0.5
"""How often a status line's elapsed time is redrawn."""


def bar(total: float | None, desc: str, unit: str) -> tqdm:
    """A progress bar to ``update`` (or iterate); silent unless stderr is a terminal."""
    return tqdm(total=total, desc=desc, unit=unit, disable=None, leave=False,
                file=sys.stderr, dynamic_ncols=True)


@contextlib.contextmanager
def simulated(duration_s: float, desc: str) -> Iterator[Callable[[float], None]]:
    """A bar over 0..``duration_s`` simulated seconds; yields the callback that
    ``sim.montecarlo.run_plan``'s ``progress`` takes."""
    seconds = math.ceil(duration_s)
    with bar(seconds, desc, "s") as shown:
        yield lambda t: shown.update(min(int(t), seconds) - shown.n)


@contextlib.contextmanager
def status(desc: str) -> Iterator[None]:
    """``desc: <elapsed>`` on one line while the block runs; silent unless stderr is a
    terminal."""
    line = tqdm(desc=desc, total=None, bar_format="{desc}: {elapsed}", disable=None,
                leave=False, file=sys.stderr, dynamic_ncols=True)
    stop = threading.Event()

    def tick() -> None:
        while not stop.wait(TICK_S):
            line.refresh()

    ticker = threading.Thread(target=tick, daemon=True, name="progress-status")
    if not line.disable:
        ticker.start()
    try:
        yield
    finally:
        stop.set()
        if ticker.is_alive():
            ticker.join()
        line.close()
