"""The estimator in SITL missions: rejections, re-initialisations, and how old the fixes are.

Flies ``--missions`` missions of ``scenarios/eccbaw.toml`` with the daemon on the SITL
plant (as `usv sitl` does) and prints, per mission, the fixes and headings the estimator
rejected, its re-initialisations inside the mission (a healthy one has none; those of the
carries between missions are counted apart), and two load effects: how long after the
positioning twin's ping the driver stamped the fix (the event loop reading the pty late),
and how far the plant's integration lagged the clock at the ping (the truth sampled old).
The machine's load average is printed with them.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/estimator_sitl.py [--missions 2] [--speed 4]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from tools.sitl import fly, sitl_daemon

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "eccbaw.toml"


def percentiles(values: list[float]) -> str:
    """median / p95 / max of ``values``."""
    if not values:
        return "none"
    v = np.asarray(values)
    return f"{np.median(v):.3f} / {np.percentile(v, 95):.3f} / {v.max():.3f}"


async def run(missions: int, speed: float, out: Path) -> None:
    """Fly and print the table."""
    async with sitl_daemon(SCENARIO, out, speed=speed) as (world, bus):
        clock = world.clock
        pings: list[tuple[int, float]] = []  # (clock ns, plant time) at each ping
        truth = world.positioning.truth

        def sampled() -> tuple[float, float]:
            now_ns = clock.now_ns()
            xy = truth()
            pings.append((now_ns, world.t))
            return xy

        world.positioning.truth = sampled
        fixes: list[int] = []
        reinits: list[bool] = []  # per re-initialisation: during a mission (AUTO)
        position_sub, event_sub = bus["position"].subscribe(512), bus["events"].subscribe(512)

        async def collect() -> None:
            async def drain(sub, sink) -> None:
                while True:
                    sink((await sub.get()).value)
            await asyncio.gather(
                drain(position_sub, lambda m: fixes.append(m.t_ns)),
                drain(event_sub, lambda e: reinits.append(
                    bus["mode"].latest.value.mode.value == "AUTO")
                    if "re-initialised" in e.text else None))

        collector = asyncio.create_task(collect())
        rows: list[tuple[int, int, int]] = []  # per mission: rejected fixes, headings, re-inits
        last = {"rej": (0, 0), "reinits": 0}

        def ended(summary) -> None:
            estimate = bus["estimate"].latest.value
            rej = (estimate.position_rejected, estimate.heading_rejected)
            inside = sum(reinits[last["reinits"]:])
            rows.append((rej[0] - last["rej"][0], rej[1] - last["rej"][1], inside))
            last.update(rej=rej, reinits=len(reinits))

        try:
            await fly(world, bus, missions, on_end=ended)
        finally:
            collector.cancel()
        offsets = np.array([t / 1e9 - plant_t for t, plant_t in pings])
        lag = offsets - offsets.min()
        ping_t = np.array([t for t, _ in pings])
        latency = [(f - ping_t[i]) / 1e9 for f in fixes
                   if (i := int(np.searchsorted(ping_t, f)) - 1) >= 0]
        print(f"speed {speed:g}, load average {os.getloadavg()[0]:.1f} / "
              f"{os.getloadavg()[1]:.1f} (1 / 5 min) on {os.cpu_count()} cores")
        print("mission  rejected fixes  rejected headings  re-initialisations in AUTO "
              "(rejections: since the last mission, its carry included)")
        for k, (rej_fix, rej_head, inside) in enumerate(rows):
            print(f"{k + 1:>7}  {rej_fix:>14}  {rej_head:>17}  {inside:>18}")
        print(f"re-initialisations in all (carries included): {len(reinits)}")
        print(f"fix stamp after the ping (sim s, median / p95 / max): {percentiles(latency)}")
        print(f"plant lag behind the clock at the ping (sim s):       "
              f"{percentiles(list(lag))}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--missions", type=int, default=2)
    parser.add_argument("--speed", type=float, default=4.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="usv-estimator-") as tmp:
        state = Path(tmp) / "state"  # a loaded machine plans slowly: no planner failsafe
        state.mkdir()
        (state / "parameters.json").write_text(json.dumps(
            {"format": "usv-parameters", "version": 1, "values": {"FS_PLAN_TMO": 600.0}}))
        asyncio.run(run(args.missions, args.speed, Path(tmp)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
