"""The control loop's ``state``: each tick publishes the estimator's latest fused estimate
(``estimate``) predicted to the tick, on a real bus and a real control loop."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from algorithms.estimator import Estimate, EstimatorNoise, predict
from daemon.app import declare_topics
from daemon.bus import Bus
from daemon.config import load_config
from daemon.control_loop import ControlLoop
from daemon.messages import ActuatorFeedback, VehicleState

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "usv.toml"


def _drain(sub) -> list[VehicleState]:
    out = []
    while (item := sub.get_nowait()) is not None:
        out.append(item.value)
    return out


@pytest.mark.asyncio
async def test_every_tick_publishes_the_latest_estimate_predicted_to_it() -> None:
    cfg = load_config(EXAMPLE)
    bus = Bus()
    bus.bind_loop(asyncio.get_running_loop())
    declare_topics(bus)
    control = ControlLoop(bus, cfg)
    states = bus["state"].subscribe(64)
    period = control.period_ns
    t0 = bus.clock.now_ns()
    control.tick(t0)
    assert _drain(states) == []  # no state before the first estimate

    cov = np.diag([0.01, 0.02, 0.001, 0.0004, 0.0009, 0.0004])
    cov[0, 3] = cov[3, 0] = 0.001
    fused = VehicleState(t0 + period // 3, (1.0, 2.0, 0.3), (0.2, 0.01, 0.05),
                         tuple(cov.ravel()), 0.14, 0.03, 4, 2)
    bus["estimate"].publish(fused)
    bus["actuator_output"].publish(ActuatorFeedback(t0, 0.5, 0.2, True))
    est0 = Estimate(fused.t_ns / 1e9, np.array([*fused.pose, *fused.nu]), cov)
    thrust = 0.5 * float(cfg.vessel.limits.thrust_max)
    force = thrust * np.array([np.cos(0.2), np.sin(0.2)])
    ticks = [t0 + k * period for k in (1, 2, 3)]
    for t in ticks:
        control.tick(t)
    got = _drain(states)
    assert [s.t_ns for s in got] == ticks  # one per tick, stamped with it
    for s, t in zip(got, ticks, strict=True):
        want = predict(est0, cfg.vessel, force, t / 1e9, EstimatorNoise())
        np.testing.assert_allclose(s.pose, want.x[:3], rtol=0, atol=1e-12)
        np.testing.assert_allclose(s.nu, want.x[3:], rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.reshape(s.cov, (6, 6)), want.P, rtol=0, atol=1e-15)
        assert s.position_std == pytest.approx(want.position_std(), rel=1e-12)
        assert s.heading_std == pytest.approx(want.heading_std(), rel=1e-12)
        assert (s.heading_rejected, s.position_rejected) == (4, 2)
    assert got[0].pose != got[-1].pose  # moving: each tick is its own prediction
    assert got[-1].position_std > got[0].position_std > np.sqrt(0.02)  # the sd grows

    # the loop reads ``estimate``, never its own output: a stray ``state`` changes nothing
    bus["state"].publish(VehicleState(ticks[-1], (50.0, 50.0, 0.0), (0.0, 0.0, 0.0),
                                      tuple(np.eye(6).ravel()), 1.0, 1.0))
    _drain(states)
    control.tick(t0 + 4 * period)
    (s,) = _drain(states)
    want = predict(est0, cfg.vessel, force, (t0 + 4 * period) / 1e9, EstimatorNoise())
    np.testing.assert_allclose(s.pose, want.x[:3], rtol=0, atol=1e-12)
    assert bus["estimate"].published == 1
