"""The estimator task: compass headings and position fixes in, the fused estimate out.

It runs ``algorithms.estimator`` on the model in force (the learned beta from the ``model``
topic) with the thrust the output driver actually applied as the input: each actuator
output moves the filter to its time stamp and sets the force from then on, so the input
is piecewise constant exactly as sent. Each measurement is predicted to and fused at its
own stamp. After ``RESET_AFTER`` consecutive fixes rejected by the gate (the vessel was
carried, or the filter diverged) the position is re-initialised from the fix, the velocity
kept with its uncertainty widened to the vessel's envelope (``RESET_NU_SD``); after as many
rejected compass headings (the vessel was turned), the heading from the compass.

The result of every fused measurement is published on ``estimate`` (about 9.65 Hz with
the compass at 8 Hz and fixes at 1.75 Hz, at irregular times); the control loop predicts
the latest one to each of its ticks and publishes that on ``state``, the control-rate
state the links and logs carry.
"""

from __future__ import annotations

import asyncio
import math

import numpy as np

from algorithms.control import wrap_angle
from algorithms.estimator import (
    Estimate,
    EstimatorNoise,
    initial,
    predict,
    update_heading,
    update_position,
)
from algorithms.model import VesselModel
from daemon.bus import Bus
from daemon.config import DaemonConfig
from daemon.messages import (
    ActuatorFeedback,
    Event,
    HeadingMeasurement,
    ModelMessage,
    PositionFix,
    Severity,
    VehicleState,
)

RESET_AFTER = 5
RESET_NU_SD = (0.3, 0.3, np.deg2rad(20.0))
"""Standard deviations (m/s, m/s, rad/s) added to the velocity's on a position reset: the
fixes that contradicted the position say nothing of the velocity, which may be anything in
the vessel's envelope (a reset to zero velocity with 5 cm/s confidence, under way at
0.2 m/s, made every following fix look wrong again: a cascade of re-initialisations)."""


class EstimatorTask:
    """Holds the current Estimate; publishes it on ``estimate`` after every fused
    measurement."""

    def __init__(self, bus: Bus, config: DaemonConfig, noise: EstimatorNoise | None = None):
        self.bus = bus
        self.model: VesselModel = config.vessel
        self.thrust_max = float(config.vessel.limits.thrust_max)
        self.heading_var = math.radians(config.compass.heading_sigma_deg) ** 2
        self.min_fix_var = config.positioning.min_sigma_m**2
        self.noise = noise or EstimatorNoise()
        self.estimate: Estimate | None = None
        self.force = np.zeros(2)
        self.first_heading: tuple[float, float] | None = None
        self.rejected = {"heading": 0, "position": 0}
        self.consecutive_fix_rejections = 0
        self.consecutive_heading_rejections = 0

    async def run(self) -> None:
        """Fuse until cancelled."""
        subs = {name: self.bus[name].subscribe(64)
                for name in ("heading", "position", "actuator_output", "model")}
        async with asyncio.TaskGroup() as group:
            for name, sub in subs.items():
                group.create_task(self._drain(name, sub))

    async def _drain(self, name: str, sub) -> None:
        handle = {"heading": self.on_heading, "position": self.on_fix,
                  "actuator_output": self.on_output, "model": self.on_model}[name]
        while True:
            handle((await sub.get()).value)

    def on_model(self, msg: ModelMessage) -> None:
        """Use the learned parameters from now on."""
        self.model = self.model.with_beta(np.array(msg.beta))

    def on_output(self, out: ActuatorFeedback) -> None:
        """The thrust that acts from ``out.t_ns`` on."""
        self._predict(out.t_ns)
        thrust = out.throttle * self.thrust_max
        self.force = np.array([thrust * math.cos(out.azimuth), thrust * math.sin(out.azimuth)])

    def _predict(self, t_ns: int) -> None:
        if self.estimate is not None and t_ns / 1e9 > self.estimate.t:
            self.estimate = predict(self.estimate, self.model, self.force, t_ns / 1e9, self.noise)

    def on_heading(self, m: HeadingMeasurement) -> None:
        """Fuse a compass heading."""
        if self.estimate is None:
            self.first_heading = (m.t_ns / 1e9, m.psi)
            return
        self._predict(m.t_ns)
        c = update_heading(self.estimate, m.psi, self.heading_var)
        self.rejected["heading"] += not c.accepted
        self.estimate = c.estimate
        if c.accepted:
            self.consecutive_heading_rejections = 0
        else:
            self.consecutive_heading_rejections += 1
            if self.consecutive_heading_rejections >= RESET_AFTER:
                self._reset_heading(m.psi)
        self._publish()

    def on_fix(self, m: PositionFix) -> None:
        """Fuse a position fix (or start the filter from the first one)."""
        cov = np.array(m.cov, dtype=float).reshape(2, 2) + np.eye(2) * self.min_fix_var
        xy = np.array(m.xy, dtype=float)
        if self.estimate is None:
            if self.first_heading is None:
                return
            self.estimate = initial(m.t_ns / 1e9, xy, cov, self.first_heading[1],
                                    self.heading_var)
            self._event(Severity.INFO, f"estimator started at ({xy[0]:.2f}, {xy[1]:.2f}) m")
            self._publish()
            return
        self._predict(m.t_ns)
        c = update_position(self.estimate, xy, cov)
        self.estimate = c.estimate
        if c.accepted:
            self.consecutive_fix_rejections = 0
        else:
            self.rejected["position"] += 1
            self.consecutive_fix_rejections += 1
            if self.consecutive_fix_rejections >= RESET_AFTER:
                self._reset_position(xy, cov)
        self._publish()

    def _reset_position(self, xy: np.ndarray, cov: np.ndarray) -> None:
        est = self.estimate
        assert est is not None
        x = est.x.copy()
        x[:2] = xy
        P = np.diag(np.diag(est.P)).copy()
        P[:2, :2] = cov
        P[3:, 3:] += np.diag(np.square(RESET_NU_SD))
        self.estimate = Estimate(est.t, x, P)
        self.consecutive_fix_rejections = 0
        self._event(Severity.WARNING, f"estimator re-initialised at ({xy[0]:.2f}, {xy[1]:.2f}) "
                    f"m after {RESET_AFTER} rejected fixes in a row")

    def _reset_heading(self, psi: float) -> None:
        """Heading from the compass, yaw rate zero, both uncorrelated with the rest: the
        vessel was turned by hand (or carried back to its start in SITL)."""
        est = self.estimate
        assert est is not None
        x, P = est.x.copy(), est.P.copy()
        x[2], x[5] = float(wrap_angle(psi)), 0.0
        for i, var in ((2, self.heading_var), (5, np.deg2rad(5.0) ** 2)):
            P[i, :], P[:, i] = 0.0, 0.0
            P[i, i] = var
        self.estimate = Estimate(est.t, x, P)
        self.consecutive_heading_rejections = 0
        self._event(Severity.WARNING, f"estimator heading re-initialised at "
                    f"{math.degrees(x[2]):.1f} deg after {RESET_AFTER} rejected headings in a row")

    def _event(self, severity: Severity, text: str) -> None:
        self.bus["events"].publish(Event(self.bus.clock.now_ns(), severity, "estimator", text))

    def _publish(self) -> None:
        est = self.estimate
        assert est is not None
        pose = (float(est.x[0]), float(est.x[1]), float(est.x[2]))
        nu = (float(est.x[3]), float(est.x[4]), float(est.x[5]))
        self.bus["estimate"].publish(VehicleState(
            int(est.t * 1e9), pose, nu, tuple(map(float, est.P.ravel())),
            est.position_std(), est.heading_std(), self.rejected["heading"],
            self.rejected["position"]))
