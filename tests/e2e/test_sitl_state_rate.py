"""The real daemon in another process (`usv sitl --speed 1` on its SITL twins, idling in
HOLD) publishes ``usv/<id>/state`` at the control rate: one per tick, stamped with it,
received over zenoh by this process; the estimator's per-measurement ``estimate`` is
still on its bus, logged in its MCAP file. About 20 s."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import zenoh

from daemon.flight_log import read_log
from daemon.messages import VehicleState
from daemon.schemas import decode
from daemon.zenoh_link import session_config
from tools.sitl_process import SitlProcess, sitl_processes

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "scenarios" / "eccbaw.toml"
RATE_HZ = 10.0
SECONDS = 8.0
VEHICLE = "rate1"


def control_rate_problems(stamps_ns: list[int], rate_hz: float) -> list[str]:
    """Why these stamps are not one per control tick at ``rate_hz`` (empty if they are)."""
    t = np.array(sorted(stamps_ns)) / 1e9
    period = 1.0 / rate_hz
    gaps = np.diff(t)
    expected = round((t[-1] - t[0]) * rate_hz) + 1
    problems = []
    if abs(len(t) - expected) > 0.015 * expected:
        problems.append(f"{len(t)} stamps where {expected} ticks fit")
    if abs(np.median(gaps) - period) > 0.002:
        problems.append(f"median gap {1e3 * np.median(gaps):.1f} ms")
    off = np.abs(gaps - period) > 0.015
    if off.mean() > 0.03:
        problems.append(f"{off.sum()} of {len(gaps)} gaps off the period by > 15 ms")
    return problems


def test_state_over_zenoh_at_the_control_rate_and_the_estimate_logged(tmp_path) -> None:
    received: list[VehicleState] = []
    out = tmp_path / "out"
    with sitl_processes() as procs:
        sitl = SitlProcess([str(SCENARIO), "--missions", "0", "--idle", "inf", "--speed", "1",
                            "--rate", str(RATE_HZ), "--vehicle-id", VEHICLE, "--out",
                            str(out)], tmp_path / "sitl.out")
        procs.append(sitl)
        sitl.wait_for(r"idle: in HOLD", time.monotonic() + 90.0)
        conf = session_config("peer", (), (sitl.zenoh_endpoint,), False)
        with zenoh.open(conf) as session:
            session.declare_subscriber(f"usv/{VEHICLE}/state", lambda sample: received.append(
                decode(VehicleState, sample.payload.to_bytes())))
            deadline = time.monotonic() + 10.0
            while not received and time.monotonic() < deadline:
                time.sleep(0.01)
            assert received, "no state over zenoh"
            time.sleep(SECONDS)
        assert sitl.proc.poll() is None, sitl.text()
        sitl.stop()
    stamps = [s.t_ns for s in received]
    assert (stamps[-1] - stamps[0]) / 1e9 > SECONDS - 0.5
    assert control_rate_problems(stamps, RATE_HZ) == []

    logs = [read_log(f) for f in sorted((out / "log").glob("*.mcap"))]
    logged = {m["t_ns"]: m for log in logs for m in log.topics.get("state", [])}
    window = [t for t in logged if stamps[0] <= t <= stamps[-1]]
    assert sorted(window) == sorted(stamps)  # what the daemon published, nothing lost
    estimates = sorted((m for log in logs for m in log.topics.get("estimate", [])),
                       key=lambda m: m["t_ns"])
    fused = [m for m in estimates if stamps[0] <= m["t_ns"] <= stamps[-1]]
    # compass 8 Hz + fixes 1.75 Hz: per fused measurement, not on the control grid
    span_s = (stamps[-1] - stamps[0]) / 1e9
    assert 8.5 < len(fused) / span_s < 11.0, len(fused) / span_s
    assert control_rate_problems([m["t_ns"] for m in fused], RATE_HZ) != []
    assert not {m["t_ns"] for m in fused} & set(stamps)
    # each state is the latest estimate moved to its tick: at rest, within millimetres, and
    # with the estimate's rejected counts
    times = np.array([m["t_ns"] for m in estimates])
    for s in received:
        k = int(np.searchsorted(times, s.t_ns, side="right")) - 1
        e = estimates[k]
        assert 0 <= s.t_ns - e["t_ns"] < 0.6e9
        assert np.hypot(s.pose[0] - e["pose"][0], s.pose[1] - e["pose"][1]) < 0.01
        assert (s.heading_rejected, s.position_rejected) == (e["heading_rejected"],
                                                               e["position_rejected"])
