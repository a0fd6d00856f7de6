"""`usv log`: read the recorder's MCAP flight logs.

``usv log summary FILE.mcap...`` prints each file's missions, durations, outcomes and
learned parameters; ``usv log plot FILE.mcap --out FILE.png`` draws the planned path,
predicted envelope and the actual track.
"""

from __future__ import annotations

import argparse
import textwrap
from pathlib import Path

from daemon.flight_log import read_log, summary


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `log` subcommand with `summary` and `plot`."""
    p = sub.add_parser("log", help="summarise or plot MCAP flight logs",
                       description=__doc__.split("\n\n")[0])
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    s = actions.add_parser("summary", help="missions, durations, outcomes, learned parameters")
    s.add_argument("files", nargs="+", type=Path, metavar="FILE.mcap")
    s.set_defaults(func=run_summary)
    q = actions.add_parser("plot", help="planned path, predicted envelope and actual track")
    q.add_argument("file", type=Path, metavar="FILE.mcap")
    q.add_argument("--out", type=Path, required=True, help="PNG file to write")
    q.set_defaults(func=run_plot)


READING_NOTE = (
    "Durations are by the vehicle's clock (simulated time under usv sitl), from a file's "
    "first message to its last, planning included. \"model after N missions\": the model "
    "in force when the file ended, learned from N completed missions (0: the a priori model).")
"""Printed after the summaries: which clock, and what the model line means."""


def run_summary(args: argparse.Namespace) -> int:
    """Print the summary of every file, then how to read them."""
    for path in args.files:
        print(summary(read_log(path)))
    print(textwrap.fill(READING_NOTE, 100))
    return 0


def run_plot(args: argparse.Namespace) -> int:
    """Write the PNG."""
    from tools.plots.flight_log_plot import plot_log

    plot_log(read_log(args.file), args.out)
    print(f"wrote {args.out}")
    return 0
