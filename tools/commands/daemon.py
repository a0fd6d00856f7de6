"""`usv daemon --config FILE`: the vehicle daemon (systemd runs it on the boat).

Reads and validates the configuration (every problem on its own line, exit code 2), then
runs until SIGTERM or SIGINT: see ``daemon.app``.
"""

from __future__ import annotations

import argparse
import asyncio
import logging

from daemon.app import run_daemon
from daemon.config import load_config


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `usv daemon`."""
    p = subparsers.add_parser("daemon", help="run the vehicle daemon",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--config", required=True, help="daemon configuration (TOML)")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING"))
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    """Run `usv daemon`."""
    config = load_config(args.config)
    logging.basicConfig(level=args.log_level, format="%(levelname)s %(name)s: %(message)s")
    return asyncio.run(run_daemon(config))
