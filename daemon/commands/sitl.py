"""`usv sitl [SCENARIO] [--missions N] [--speed X] [--vehicle-id ID] [--idle S]
[--signing PASSPHRASE]`: the daemon flying missions in SITL.

Starts the SITL plant with its sensor and actuator twins on pseudo-terminals and a
temporary sysfs PWM tree (``sim.sitl``), and the real daemon in this process on a config
written for those devices: its drivers read and write the twins' real byte streams. It
arms with the RC stick gesture, selects AUTO with the RC switch, lets the daemon plan,
fly and learn, and prints a summary per mission. The daemon's model, its log (MCAP) and
a plot of each mission are written under --out.

The daemon's MAVLink and zenoh links listen on free loopback ports (printed first). It is
``usv/<ID>/...`` on zenoh (``--vehicle-id``, default "sitl") and MAVLink system ID's
trailing number if that is in 1..255 (``usv7`` -> 7), else 1. ``--connect`` another
vehicle's zenoh endpoint to join its network. ``--idle S`` keeps it alive in HOLD for S
wall-clock seconds after its missions; ``--missions 0 --idle S`` flies none and idles
disarmed (one of a fleet commanded by ``usv gcs``). SIGTERM or Ctrl-C stops the daemon
cleanly (log files finished, zenoh session closed).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import math
import re
import signal
from pathlib import Path

import numpy as np

from algorithms.model import PARAM_INDEX, PARAM_NAMES
from algorithms.scenario import load_scenario
from daemon.errors import UserError
from daemon.mavlink_link import write_signing_key
from sim.sitl import MissionSummary, fly, sitl_daemon, wait_for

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
    p.add_argument("--signing", metavar="PASSPHRASE",
                   help="sign MAVLink with the passphrase's key (MAVProxy: signing key "
                        "PASSPHRASE); unsigned commands are then dropped")
    p.set_defaults(func=main)


def summary_lines(s: MissionSummary) -> list[str]:
    """The printed summary of one mission."""
    lines = [f"mission {s.mission}:"]
    if s.plan is not None:
        lines.append(f"  plan       {s.plan.plan}  ({s.plan.planner})")
        lines.append(f"  predicted  T = {s.plan.duration:.1f} s, Phit = {s.plan.p_hit:.3g}, "
                     f"cost = {s.plan.cost:.1f}, planned in {s.plan.wall_time_s:.2f} s")
    if s.result is not None:
        outcome = "reached the goal" if s.result.reached else "did NOT reach the goal"
        lines.append(f"  outcome    {outcome}: {s.result.reason}, {s.result.duration:.1f} s, "
                     f"estimate {s.result.distance_to_goal:.2f} m / truth "
                     f"{s.true_distance:.2f} m from the goal")
    if s.model is not None:
        free = [n for n in PARAM_NAMES if s.model.std[PARAM_INDEX[n]] > 0]
        learned = ", ".join(f"{n} = {s.model.beta[PARAM_INDEX[n]]:.4g} +- "
                            f"{s.model.std[PARAM_INDEX[n]]:.2g}" for n in free)
        alpha = ", ".join(f"{a:.3g}" for a in s.model.alpha)
        lines.append(f"  learned    {learned} (missions {s.model.missions}, alpha {alpha})")
    else:
        lines.append("  learned    (no model update)")
    return lines


def plot_mission(s: MissionSummary, scenario, path: Path) -> None:
    """The true track, the planned mean path and the obstacles of one mission (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5))
    for poly in scenario.obstacles:
        x, y = poly.exterior.xy
        ax.fill(x, y, color="0.6")
    if s.plan is not None and s.plan.mean_path:
        path_xy = np.array(s.plan.mean_path)
        sd = np.array(s.plan.cross_track_std)
        ax.plot(path_xy[:, 0], path_xy[:, 1], "b--", lw=1, label="planned mean path")
        ax.scatter(path_xy[:, 0], path_xy[:, 1], s=(sd / max(sd.max(), 1e-9)) * 40, c="b",
                   alpha=0.3, label="cross-track sd (size)")
    track = np.array(s.track)
    if len(track):
        ax.plot(track[:, 1], track[:, 2], "k-", lw=1.2, label="true track")
    ax.add_patch(plt.Circle(scenario.goal, scenario.goal_tolerance, fill=False, color="g"))
    ax.plot(*scenario.goal, "g*", ms=10, label="goal")
    ax.set_aspect("equal")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.legend(fontsize=8, loc="best")
    ax.set_title(f"mission {s.mission}: {s.plan.plan if s.plan else 'no plan'}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


async def run_sitl(scenario_path: Path, missions: int, speed: float, rate: float, out: Path,
                   seed: int = 0, vehicle_id: str = "sitl", idle_s: float = 0.0,
                   connect: tuple[str, ...] = (), signing: str | None = None
                   ) -> list[MissionSummary] | None:
    """Fly the missions, then idle in HOLD for ``idle_s`` s; returns the missions' summaries,
    or None if SIGTERM/SIGINT stopped it before the missions ended."""
    loop = asyncio.get_running_loop()
    terminated = asyncio.Event()  # the daemon sets it on SIGTERM/SIGINT once it runs
    for sig in (signal.SIGTERM, signal.SIGINT):  # until then, this does
        loop.add_signal_handler(sig, terminated.set)
    key_file = None
    if signing is not None:
        key_file = out / "state" / "mavlink-signing.key"
        write_signing_key(key_file, signing)
    async with sitl_daemon(scenario_path, out, speed=speed, rate=rate, seed=seed,
                           vehicle_id=vehicle_id, stop=terminated, zenoh_connect=connect,
                           signing_key_file=key_file) as (world, bus):
        tm = world.telemetry
        signed = ", signed" if signing is not None else ""
        print(f"MAVLink: a ground station on udpin:127.0.0.1:{tm.mavlink_port} (system "
              f"{tm.system_id}{signed}); zenoh: usv gcs --connect {tm.zenoh_endpoint} (vehicle "
              f"{tm.vehicle_id})", flush=True)
        summaries: list[MissionSummary] | None = None

        async def work() -> None:
            nonlocal summaries
            if missions:
                summaries = await fly(world, bus, missions)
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
    if not (args.speed > 0 and math.isfinite(args.speed)) or args.speed > 20:
        raise UserError("--speed must be a number in (0, 20]")
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    out = args.out
    if args.fresh:
        (out / "state" / "learned_model.json").unlink(missing_ok=True)
    scenario = load_scenario(args.scenario)
    summaries = asyncio.run(run_sitl(Path(args.scenario), args.missions, args.speed,
                                     args.rate, out, args.seed, args.vehicle_id, args.idle,
                                     tuple(args.connect), args.signing))
    if summaries is None:
        return 1
    out.mkdir(parents=True, exist_ok=True)
    for s in summaries:
        print("\n".join(summary_lines(s)))
        png = out / f"mission{s.mission}.png"
        plot_mission(s, scenario, png)
        print(f"  plot       {png}")
    print(f"log and model under {out}/log and {out}/state")
    reached = all(s.result is not None and s.result.reached for s in summaries)
    return 0 if reached else 1
