"""`usv gcs`: watch every vehicle on the zenoh network, and command one.

Without flags it redraws a table of every vehicle (mode, arming, position, heading,
speed, maneuver, predicted Phit, health, failsafe, last events) until Ctrl-C. With
``--send-mission SCENARIO``, ``--arm`` / ``--disarm``, ``--mode MODE`` (each needs
``--vehicle ID``) it sends those commands in that order and prints each reply; ``--once``
prints one snapshot and exits. The exit code is 1 if a command was refused.
"""

from __future__ import annotations

import argparse
import sys
import time

import zenoh

from algorithms.scenario import load_scenario
from daemon.errors import UserError
from daemon.messages import Mode
from daemon.telemetry_messages import ArmRequest, ModeRequest
from daemon.zenoh_link import session_config
from tools.commands._shared import check_positive
from tools.ground_station import Fleet, mission_from_scenario, render, send_command

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
REFRESH_S = 0.5


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `gcs` subcommand."""
    p = sub.add_parser("gcs", help="ground station: watch and command vehicles over zenoh",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--vehicle", help="only this vehicle id (required to send commands)")
    p.add_argument("--connect", action="append",
                   help=f"zenoh endpoint to connect to (repeatable; default {DEFAULT_ENDPOINT})")
    p.add_argument("--listen", action="append", default=[], help="zenoh endpoint to listen on")
    p.add_argument("--send-mission", metavar="SCENARIO", help="send this scenario's goal and "
                   "obstacles as the mission")
    p.add_argument("--mode", choices=[m.value for m in Mode], help="switch to this mode")
    arming = p.add_mutually_exclusive_group()
    arming.add_argument("--arm", action="store_true", help="arm the thruster")
    arming.add_argument("--disarm", action="store_true", help="disarm the thruster")
    p.add_argument("--once", action="store_true", help="print one snapshot and exit")
    p.add_argument("--timeout", type=float, default=3.0,
                   help="seconds to wait for answers (default 3)")
    p.set_defaults(func=run)


def _commands(args: argparse.Namespace) -> list[tuple[str, object]]:
    commands: list[tuple[str, object]] = []
    if args.send_mission:
        scenario = load_scenario(args.send_mission)
        commands.append(("mission", mission_from_scenario(scenario, "usv gcs")))
    if args.arm or args.disarm:
        commands.append(("arm", ArmRequest(bool(args.arm))))
    if args.mode:
        commands.append(("mode", ModeRequest(Mode(args.mode))))
    if commands and not args.vehicle:
        raise UserError("commands need --vehicle ID")
    return commands


def run(args: argparse.Namespace) -> int:
    """Send the commands asked for, then show the fleet."""
    check_positive(args.timeout, "--timeout", "seconds")
    commands = _commands(args)
    conf = session_config("peer", tuple(args.listen), tuple(args.connect or [DEFAULT_ENDPOINT]),
                          False)
    refused = False
    with zenoh.open(conf) as session:
        fleet = Fleet(args.vehicle)
        fleet.subscribe(session)
        fleet.discover(session, args.timeout)
        for name, payload in commands:
            reply = send_command(session, args.vehicle, name, payload, args.timeout)
            verdict = "accepted" if reply.accepted else f"refused: {reply.reason}"
            print(f"{args.vehicle} {name}: {verdict}")
            refused |= not reply.accepted
        if args.once:
            fleet.query(session, args.timeout)
            print(render(fleet.snapshot()))
        elif not commands:
            try:
                while True:
                    sys.stdout.write("\x1b[H\x1b[2J" + render(fleet.snapshot()) + "\n")
                    sys.stdout.flush()
                    time.sleep(REFRESH_S)
            except KeyboardInterrupt:
                pass
    return 1 if refused else 0
