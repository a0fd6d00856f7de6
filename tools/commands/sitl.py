"""`usv sitl [SCENARIO] [--missions N] [--speed X] [--vehicle-id ID] [--idle S]
[--signing PASSPHRASE] [--learn b3=0.05] [--change "b3*2@mission3"]`: the daemon flying
missions in SITL.

Starts the SITL plant with its sensor and actuator twins on pseudo-terminals and a
temporary sysfs PWM tree (``tools.sitl``), and the real daemon in this process on a config
written for those devices: its drivers read and write the twins' real byte streams. It
arms with the RC stick gesture, selects AUTO with the RC switch, lets the daemon plan,
fly and learn, and prints a summary per mission. The daemon's model, its log (MCAP) and
a plot of each mission are written under --out.

The daemon's MAVLink and zenoh links listen on free loopback ports (printed first). It is
``usv/<ID>/...`` on zenoh (``--vehicle-id``, default "sitl") and MAVLink system ID's
trailing number if that is in 1..255 (``usv7`` -> 7), else 1. ``--connect`` another
vehicle's zenoh endpoint to join its network. ``--idle S`` keeps it alive in HOLD for S
wall-clock seconds after its missions; ``--missions 0 --idle S`` flies none and idles
disarmed (one of a fleet commanded by ``usv gcs``). ``--foxglove [PORT]`` serves the live
view to Foxglove on ws://127.0.0.1:PORT (default 8765). SIGTERM or Ctrl-C stops the daemon
cleanly (log files finished, zenoh session closed).

``--learn NAME=SD,...`` frees those parameters in the daemon's ``[learning]`` (default
b3 = 0.01): its planner plans with their learned uncertainty, its learner learns them.
``--change NAME{*,+,=}X@missionK`` changes the plant's truth before this run's mission K
(the thesis's four-mission procedure, 5.5); with either, each mission also prints its row
of Table 5.2: plan, T, Phit, estimate and sd before and after, alpha, truth.
"""

from __future__ import annotations

import argparse
import asyncio
import concurrent.futures
import contextlib
import logging
import math
import re
import signal
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from algorithms.model import PARAM_INDEX, PARAM_NAMES, ModelError
from algorithms.plan_io import format_probability
from algorithms.scenario import Scenario, load_scenario
from daemon.config import CONTROL_RATE_HZ
from daemon.errors import UserError
from daemon.mavlink_link import write_signing_key
from daemon.mission_intake import InvalidMissionError, check_mission, scenario_mission
from daemon.planner_service import uncertainty_text
from tools.commands._shared import parse_learn
from tools.commands.learn import Change, parameter_alpha, parse_changes
from tools.sitl import (
    DEFAULT_PRIOR_STD,
    HarnessTimeoutError,
    MissionFailedError,
    MissionSummary,
    fly,
    sitl_daemon,
    wait_for,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure

DEFAULT_SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "eccbaw.toml"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `usv sitl`."""
    p = subparsers.add_parser("sitl", help="fly missions with the daemon on the SITL plant",
                              description=__doc__.split("\n\n")[0],
                              epilog=__doc__.split("\n\n")[2])
    p.add_argument("scenario", nargs="?", default=str(DEFAULT_SCENARIO),
                   help="scenario TOML (default scenarios/eccbaw.toml)")
    p.add_argument("--missions", type=int, default=1,
                   help="missions to fly (default 1; 0: none, with --idle)")
    p.add_argument("--speed", type=float, default=4.0,
                   help="simulated seconds per wall-clock second (default 4)")
    p.add_argument("--rate", type=float, default=10.0, help="control rate, Hz (default 10)")
    p.add_argument("--out", type=Path, default=Path("sitl-output"),
                   help="directory for the model, the log and the plots (default sitl-output)")
    p.add_argument("--fresh", action="store_true",
                   help="forget the model learned in earlier runs under --out")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--vehicle-id", default="sitl", metavar="ID",
                   help="zenoh vehicle id, usv/ID/... (default sitl); its trailing number in "
                        "1..255 is the MAVLink system id, else 1")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="zenoh endpoint to connect to, e.g. another SITL vehicle's "
                        "tcp/127.0.0.1:PORT, so that they form one network (repeatable)")
    p.add_argument("--idle", type=float, default=0.0, metavar="S",
                   help="then stay in HOLD for S wall-clock seconds (default 0; 'inf': until "
                        "SIGTERM); with --missions 0, idle disarmed without flying")
    p.add_argument("--foxglove", type=int, nargs="?", const=8765, default=None, metavar="PORT",
                   help="serve the live view to Foxglove on ws://127.0.0.1:PORT (default 8765)")
    p.add_argument("--signing", metavar="PASSPHRASE",
                   help="sign MAVLink with the passphrase's key (MAVProxy: signing key "
                        "PASSPHRASE); unsigned commands are then dropped")
    p.add_argument("--learn", help="free parameters and their a priori sd for the daemon's "
                   "learner and planner, e.g. b3=0.05 (default b3=0.01)")
    p.add_argument("--change", action="append", default=[], metavar="CHANGE",
                   help="change the true plant before a mission of this run, e.g. "
                        "b3*2@mission3 (repeatable)")
    p.set_defaults(func=main)


TABLE_HEADER = (f"{'Mission':>7} {'Motion plan':<16} {'T (s)':>6} {'Phit':>7} {'Param':<5} "
                f"{'beta_0':>9} {'sd_0':>8} {'beta_N':>9} {'sd_N':>8} {'alpha':>6} "
                f"{'truth':>9}")
"""The layout of Tables 5.2-5.4, with the plant's truth beside."""


def table_rows(s: MissionSummary, names: list[str]) -> list[str]:
    """One mission's rows of Table 5.2, one per free parameter: the model in force before
    it (what it was planned with) and after it (the posterior of 4.5.2)."""
    rows = []
    for j, name in enumerate(names):
        i = PARAM_INDEX[name]
        if j == 0 and s.plan is not None:
            head = (f"{s.mission:>7} {s.plan.plan:<16} {s.plan.duration:6.1f} "
                    f"{format_probability(s.plan.p_hit):>7}")
        else:
            head = f"{s.mission if j == 0 else '':>7} {'':<16} {'':>6} {'':>7}"

        def cell(m, width: int, i: int = i) -> str:
            return (f"{m.beta[i]:>9.4g} {m.std[i]:>{width}.3g}" if m is not None
                    else f"{'-':>9} {'-':>{width}}")

        alpha = (parameter_alpha(s.model.alpha, name) if s.model is not None and s.model.alpha
                 else float("nan"))
        truth = f"{s.truth[i]:>9.4g}" if s.truth is not None else f"{'-':>9}"
        rows.append(f"{head} {name:<5} {cell(s.prior, 8)} {cell(s.model, 8)} {alpha:>6.3g} "
                    f"{truth}")
    return rows


def summary_lines(s: MissionSummary) -> list[str]:
    """The printed summary of one mission."""
    lines = [f"mission {s.mission}:"]
    if s.plan is not None:
        lines.append(f"  plan       {s.plan.plan}  ({s.plan.planner})")
        lines.append(f"  predicted  T = {s.plan.duration:.1f} s, Phit = "
                     f"{format_probability(s.plan.p_hit)}, cost = {s.plan.cost:.1f} s, "
                     f"planned in {s.plan.wall_time_s:.2f} s")
        if s.plan.uncertain:
            lines.append(f"  model      {uncertainty_text(s.plan).removeprefix('; ')}")
    if s.result is not None:
        outcome = "reached the goal" if s.result.reached else "did NOT reach the goal"
        lines.append(f"  outcome    {outcome}: {s.result.reason}, {s.result.duration:.1f} s, "
                     f"estimate {s.result.distance_to_goal:.2f} m / truth "
                     f"{s.true_distance:.2f} m from the goal")
    if s.model is None:
        lines.append("  learned    (no model update)")
        return lines
    free = [n for n in PARAM_NAMES if s.model.std[PARAM_INDEX[n]] > 0]
    learned = ", ".join(f"{n} = {s.model.beta[PARAM_INDEX[n]]:.4g} +- "
                        f"{s.model.std[PARAM_INDEX[n]]:.2g}" for n in free)
    n = s.model.missions
    lines.append(f"  learned    {learned} (1 sd; the model has learned from {n} "
                 f"mission{'' if n == 1 else 's'} under --out)")
    if s.model.alpha and free:
        alpha = ", ".join(f"{parameter_alpha(s.model.alpha, name):.3g} for {name}"
                          for name in free)
        lines.append(f"  alpha      {alpha} (4.118: 1 when this mission's prediction errors "
                     "were as the model expected; above 1 its sd was widened by sqrt(alpha))")
    return lines


MISSION_PNG = re.compile(r"mission([0-9]+)\.png")


def next_mission_number(out: Path) -> int:
    """The number of this run's first mission: one after the highest ``missionN.png``
    already under ``out``, so repeated runs on one --out never reuse a number or a file."""
    numbers = [int(m.group(1)) for f in out.glob("mission*.png")
               if (m := MISSION_PNG.fullmatch(f.name))]
    return max(numbers, default=0) + 1


def plot_mission(s: MissionSummary, scenario: Scenario, path: Path) -> Figure:
    """The true track, the planned mean path with its one-sigma cross-track envelope, the
    obstacles and the goal of one mission, its outcome in the title (PNG); the Figure."""
    from tools.plots.plots import plot_flown_mission

    if s.result is None:
        outcome = "no result"
    else:
        outcome = ("reached the goal" if s.result.reached else "did NOT reach the goal") + (
            f" ({s.result.reason})" if s.result.reason else "")
    plan = s.plan
    title = (f"mission {s.mission}: {plan.plan if plan else 'no plan'}, {outcome}"
             + (f"\npredicted T = {plan.duration:.1f} s, Phit = "
                f"{format_probability(plan.p_hit)}" if plan else ""))
    obstacles = [np.asarray(poly.exterior.coords) for poly in scenario.obstacles]
    track = np.array(s.track)[:, 1:3] if s.track else np.zeros((0, 2))
    return plot_flown_mission(
        path, obstacles, scenario.goal, scenario.goal_tolerance,
        np.array(plan.mean_path) if plan else np.zeros((0, 2)),
        np.array(plan.cross_track_std) if plan else np.zeros(0), track, title,
        start=np.asarray(scenario.start)[:2])


async def run_sitl(scenario_path: Path, missions: int, speed: float, rate: float, out: Path,
                   seed: int = 0, vehicle_id: str = "sitl", idle_s: float = 0.0,
                   connect: tuple[str, ...] = (), foxglove_port: int | None = None,
                   signing: str | None = None,
                   on_end: Callable[[MissionSummary], None] | None = None,
                   first_number: int = 1, prior_std: dict[str, float] | None = None,
                   changes: tuple[Change, ...] = ()) -> list[MissionSummary] | None:
    """Fly the missions (numbered from ``first_number``, each handed to ``on_end`` as it
    ends), then idle in HOLD for ``idle_s`` s; returns the missions' summaries, or None if
    SIGTERM/SIGINT stopped it before the missions ended. ``foxglove_port``: serve the
    Foxglove live view there; ``signing``: the MAVLink signing passphrase; ``prior_std``:
    the daemon's free parameters; ``changes``: of the plant's truth, before this run's
    mission K."""
    loop = asyncio.get_running_loop()
    foxglove = ("" if foxglove_port is None else
                f"\n[foxglove]\nenabled = true\nport = {foxglove_port}\n")
    terminated = asyncio.Event()  # the daemon sets it on SIGTERM/SIGINT once it runs
    for sig in (signal.SIGTERM, signal.SIGINT):  # until then, this does
        loop.add_signal_handler(sig, terminated.set)
    key_file = None
    if signing is not None:
        key_file = out / "state" / "mavlink-signing.key"
        write_signing_key(key_file, signing)
    async with sitl_daemon(scenario_path, out, speed=speed, rate=rate, seed=seed,
                           vehicle_id=vehicle_id, stop=terminated,
                           zenoh_connect=connect, extra=foxglove,
                           signing_key_file=key_file, prior_std=prior_std) as (world, bus):

        def before(mission: int) -> None:
            beta = world.truth.beta
            for change in changes:
                if change.mission == mission:
                    beta = change.apply(beta)
            if beta is not world.truth.beta:
                world.change_truth(beta)
        tm = world.telemetry
        signed = ", signed" if signing is not None else ""
        print(f"MAVLink: a ground station on udpin:127.0.0.1:{tm.mavlink_port} (system "
              f"{tm.system_id}{signed}); zenoh: usv gcs --connect {tm.zenoh_endpoint} (vehicle "
              f"{tm.vehicle_id})", flush=True)
        if foxglove_port is not None:
            print(f"Foxglove: Open connection > Foxglove WebSocket > "
                  f"ws://127.0.0.1:{foxglove_port}", flush=True)
        summaries: list[MissionSummary] | None = None

        async def work() -> None:
            nonlocal summaries
            if missions:
                summaries = await fly(world, bus, missions, on_end, first_number, before)
            else:
                await wait_for(lambda: bus["state"].latest is not None, world.clock, 30.0,
                               "a state estimate")
                summaries = []
            if idle_s > 0:
                print(f"idle: in HOLD for {idle_s:g} s", flush=True)
                await asyncio.sleep(idle_s if math.isfinite(idle_s) else 1e9)

        task = asyncio.create_task(work())
        stopping = asyncio.create_task(terminated.wait())
        try:
            await asyncio.wait((task, stopping), return_when=asyncio.FIRST_COMPLETED)
        finally:
            for t in (task, stopping):
                t.cancel()
            await asyncio.gather(stopping, return_exceptions=True)
            with contextlib.suppress(asyncio.CancelledError):
                await task  # re-raises what the missions raised
        if terminated.is_set():
            print("stopped by a signal", flush=True)
        return summaries


def main(args: argparse.Namespace) -> int:
    """Run `usv sitl`."""
    if args.missions < 0 or (args.missions == 0 and not args.idle > 0):
        raise UserError("--missions must be at least 1 (or 0 with --idle S)")
    if not args.idle >= 0:
        raise UserError("--idle must be a number of seconds >= 0")
    if not re.fullmatch(r"[A-Za-z0-9_.-]{1,64}", args.vehicle_id):
        raise UserError(f"--vehicle-id {args.vehicle_id!r}: use 1 to 64 letters, digits, "
                        "'_', '.' or '-'")
    if args.foxglove is not None and not 1 <= args.foxglove <= 65535:
        raise UserError(f"--foxglove {args.foxglove}: a TCP port in 1..65535")
    if not (args.speed > 0 and math.isfinite(args.speed)) or args.speed > 20:
        raise UserError("--speed must be a number in (0, 20]")
    lo, hi = CONTROL_RATE_HZ
    if not (lo <= args.rate <= hi and float(args.rate).is_integer()):
        raise UserError(f"--rate must be a whole number of Hz in {lo:g}..{hi:g} (a multiple "
                        f"of the learner's 1 Hz), got {args.rate:g}")
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    scenario = load_scenario(args.scenario)
    if scenario.actuator != "limited":
        raise UserError(f"{args.scenario}: actuator \"{scenario.actuator}\" cannot be flown in "
                        "SITL, whose thruster has the vessel's limits: remove the key")
    try:  # the daemon would refuse it too, but naming its temporary config file
        check_mission(scenario_mission(scenario))
    except InvalidMissionError as exc:
        raise UserError(f"{args.scenario}: {exc}") from None
    prior_std = parse_learn(args.learn) if args.learn is not None else None
    changes = parse_changes(args.change, args.missions)
    try:
        for change in changes:
            scenario.vessel.with_beta(change.apply(scenario.vessel.beta))
    except ModelError as exc:
        raise UserError(f"--change: {exc}") from None
    names = [n for n in PARAM_NAMES if n in (prior_std or DEFAULT_PRIOR_STD)]
    table = prior_std is not None or bool(changes)
    out = args.out
    if args.fresh:
        (out / "state" / "learned_model.json").unlink(missing_ok=True)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: {exc.strerror}") from None
    with concurrent.futures.ThreadPoolExecutor(1) as plotter:  # off the daemon's event loop

        def report(s: MissionSummary) -> None:
            png = out / f"mission{s.mission}.png"
            lines = [*summary_lines(s), f"  plot       {png}"]
            if table:
                lines += [TABLE_HEADER, *table_rows(s, names)]
            print("\n".join(lines), flush=True)
            plotter.submit(plot_mission, s, scenario, png)

        try:
            summaries = asyncio.run(run_sitl(
                Path(args.scenario), args.missions, args.speed, args.rate, out, args.seed,
                args.vehicle_id, args.idle, tuple(args.connect), foxglove_port=args.foxglove,
                signing=args.signing, on_end=report, first_number=next_mission_number(out),
                prior_std=prior_std, changes=changes))
        except (MissionFailedError, HarnessTimeoutError) as exc:  # the summaries are printed
            raise UserError(f"{args.scenario}: {exc}") from None
    if summaries is None:
        return 1
    print(f"log and model under {out}/log and {out}/state")
    reached = all(s.result is not None and s.result.reached for s in summaries)
    return 0 if reached else 1
