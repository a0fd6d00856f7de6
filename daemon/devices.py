"""The device tasks: each driver of ``drivers/`` started from the config, publishing on the bus.

Drivers publish (measurement, health) through a callback; here the callbacks turn them
into bus messages (``heading``, ``position``, ``rc``, ``actuator_output``) and a
``driver_status`` beside each. The actuator task also follows the ``actuator`` topic: every
command the control loop publishes becomes the driver's command, and the driver falls back
to zero thrust by itself when commands stop (its command timeout). Every driver stamps its
data with the daemon's clock.

A missing or silent device is an expected condition, not a crash: each task is watched
(``watch``), so its status reaches ``health`` (and from there zenoh's ``health`` and
MAVLink's SYS_STATUS) every second even when it sends nothing, and each problem is one event
(the log, zenoh ``events``, MAVLink STATUSTEXT) naming the device and port, once until the
device works again ("compass on /dev/ttyS0: no such port; retrying"), and once when it
does. The drivers retry with backoff; a TCM2 that does not answer its start-up commands is
retried here.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Awaitable, Callable

from daemon.bus import Bus
from daemon.config import DaemonConfig
from daemon.messages import (
    ActuatorFeedback,
    DriverStatus,
    Event,
    HeadingMeasurement,
    PositionFix,
    RcInput,
    Severity,
)
from drivers import positioning, rc, tcm2
from drivers.actuators import ActuatorDriver, ActuatorOutput, SysfsPwmOutput, maestro_output
from drivers.common import DriverHealth
from drivers.positioning import PositioningDriver, PositionMeasurement
from drivers.rc import RcReceiver, RcState
from drivers.tcm2 import CompassMeasurement, Tcm2ConfigurationError, Tcm2Driver

WATCH_PERIOD_S = 1.0
COMPASS_RETRY_S = (1.0, 30.0)
"""Backoff between start-up attempts of a TCM2 that does not answer: first, largest."""


def problem(health: DriverHealth) -> str | None:
    """What keeps a device from working, one line; "" while it works, None while it starts
    (nothing to say yet)."""
    if health.state == "starting":  # a driver that failed before its link opened says why
        return None if health.connected or not health.last_error else health.last_error
    if health.state == "ok":
        return ""
    if health.state == "stalled":
        return "port open but silent (check power, wiring and baud rate)"
    return health.last_error or health.state


def _status(bus: Bus, health: DriverHealth) -> None:
    bus["driver_status"].publish(DriverStatus(
        health.name, health.connected, health.state, health.rate_hz, health.last_good_ns,
        health.checksum_errors, health.resyncs, health.dropped_frames, health.reconnects,
        problem(health) or ""))


async def watch(bus: Bus, port: str, health: DriverHealth) -> None:
    """Publish the device's status every period, and an event for each problem the first
    time it is seen since the device last worked (a retry that alternates between two, such
    as a silent port and a TCM2 that does not answer, says each once), and when it works
    again (see the module docstring)."""
    reported: set[str] = set()
    what = f"{health.name} on {port}"
    reconnects = health.reconnects
    while True:
        _status(bus, health)
        now = problem(health)
        if now == "" and not reported and health.reconnects > reconnects and health.last_error:
            # failed and reopened between two looks: said all the same, and that it works
            reported.add(health.last_error)
            bus["events"].publish(Event(bus.clock.now_ns(), Severity.WARNING, "devices",
                                        f"{what}: {health.last_error}; reopened"))
        reconnects = health.reconnects
        if now and now not in reported:
            reported.add(now)
            bus["events"].publish(Event(bus.clock.now_ns(), Severity.WARNING, "devices",
                                        f"{what}: {now.removeprefix(f'{port}: ')}; retrying"))
        elif now == "" and reported:
            reported.clear()
            bus["events"].publish(Event(bus.clock.now_ns(), Severity.INFO, "devices",
                                        f"{what}: working"))
        await bus.clock.sleep(WATCH_PERIOD_S)


async def _watched(bus: Bus, port: str, health: DriverHealth, run: Awaitable[None]) -> None:
    """Await the device task ``run`` with ``watch`` beside it."""
    watcher = asyncio.create_task(watch(bus, port, health))
    try:
        await run
    finally:
        watcher.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await watcher


async def compass_task(bus: Bus, config: DaemonConfig) -> None:
    """The TCM2 compass: configured at start, then headings at 8 Hz."""

    def publish(m: CompassMeasurement, health: DriverHealth) -> None:
        bus["heading"].publish(HeadingMeasurement(m.t_ns, m.psi, m.pitch, m.roll))
        _status(bus, health)

    port, health = config.compass.port, DriverHealth("compass")
    await _watched(bus, port, health, _compass_attempts(bus, lambda: Tcm2Driver(
        tcm2.serial_link(port, health), publish, health=health, frame=config.compass.frame,
        clock=bus.clock.now_ns)))


async def _compass_attempts(bus: Bus, driver: Callable[[], Tcm2Driver]) -> None:
    """Run the compass driver, starting it again with backoff while start-up is not answered
    (a missing port stays the serial link's "disconnected")."""
    backoff = COMPASS_RETRY_S[0]
    while True:
        tcm2 = driver()
        try:
            await tcm2.run()
        except Tcm2ConfigurationError as exc:
            if tcm2.health.state != "disconnected":
                tcm2.health.state, tcm2.health.last_error = "no_answer", str(exc)
        await bus.clock.sleep(backoff)
        backoff = min(2 * backoff, COMPASS_RETRY_S[1])


async def positioning_task(bus: Bus, config: DaemonConfig) -> None:
    """The HX900 ultrasonic positioning behind its radio modem."""

    def publish(m: PositionMeasurement, health: DriverHealth) -> None:
        xy = (float(m.xy[0]), float(m.xy[1]))
        cov = tuple(float(c) for c in m.covariance.ravel())
        bus["position"].publish(PositionFix(m.t_ns, xy, cov))  # type: ignore[arg-type]
        _status(bus, health)

    cfg = config.positioning
    health = DriverHealth("positioning")
    driver = PositioningDriver(positioning.serial_link(cfg.port, health), publish, health=health,
                               baseline=cfg.baseline, grammar_name=cfg.grammar,
                               clock=bus.clock.now_ns)
    await _watched(bus, cfg.port, health, driver.run())


async def rc_task(bus: Bus, config: DaemonConfig) -> None:
    """The RC receiver (SBUS or PPM capture): sticks, mode switch, signal loss."""

    def publish(state: RcState, health: DriverHealth) -> None:
        switch = state.switch.name if state.switch is not None else None
        bus["rc"].publish(RcInput(state.t_ns, state.signal_ok, state.throttle, state.azimuth,
                                  switch, state.reason))
        _status(bus, health)

    cfg = config.rc
    health = DriverHealth("rc")
    await _watched(bus, cfg.port, health, RcReceiver(
        rc.serial_link(cfg.port, cfg.protocol, health), rc.stream_decoder(cfg.protocol),
        cfg.config, health=health, publish=publish, clock=bus.clock.now_ns,
        sleep=bus.clock.sleep).run())


def actuator_driver(bus: Bus, config: DaemonConfig) -> ActuatorDriver:
    """The output driver of the configured backend, publishing what it sends."""
    cfg = config.actuators
    health = DriverHealth("actuators")
    neutral = config.calibration.neutral_pulses()
    if cfg.backend == "sysfs":
        output = SysfsPwmOutput(neutral, health=health, chip=cfg.chip, root=cfg.sysfs_root)
    else:
        output = maestro_output(cfg.port, neutral, health=health)

    def publish(out: ActuatorOutput, h: DriverHealth) -> None:
        bus["actuator_output"].publish(
            ActuatorFeedback(out.t_ns, out.throttle, out.azimuth_rad, out.fresh_command))
        if h.samples % 25 == 1 or h.state != "ok":
            _status(bus, h)

    return ActuatorDriver(output, config.calibration, health=health, publish=publish,
                          period_s=cfg.period_s, command_timeout_s=cfg.command_timeout_s,
                          clock=bus.clock.now_ns)


async def actuator_task(bus: Bus, config: DaemonConfig) -> None:
    """Follow the control loop's commands; neutral at start, on errors and on the way out."""
    driver = actuator_driver(bus, config)
    commands = bus["actuator"].subscribe(4)

    async def follow() -> None:
        while True:
            cmd = (await commands.get()).value
            driver.command(cmd.throttle, cmd.azimuth)

    follower = asyncio.create_task(follow())
    cfg = config.actuators
    port = cfg.port if cfg.backend == "maestro" else f"{cfg.sysfs_root}/pwmchip{cfg.chip}"
    try:
        await _watched(bus, port, driver.health, driver.run())
    finally:
        follower.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await follower
        commands.close()
