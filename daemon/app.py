"""The daemon process: every task in one TaskGroup, supervised, sharing only the bus and clock.

A task that raises is reported (a CRITICAL event and the log) and restarted after a
backoff; it never dies silently. A crash of the control loop also commands zero thrust at
once (the output driver would stop the thruster by itself after its command timeout), and
the restarted loop starts in HOLD with the failsafe latch set, so a crash always ends in a
safe state.

Start-up: the learned model is loaded, the configured mission published, the tasks
started; READY=1 goes to systemd once the control loop is ticking, and WATCHDOG=1 at half
the watchdog period for as long as it keeps ticking.

Ground stations: the MAVLink and zenoh links (when enabled in the config) are supervised
like every other task, so a link that crashes is reported and reopened (each closes its
port or zenoh session on every exit path); their commands reach one CommandChannel that
``daemon.ground_commands`` answers through the control loop's mode manager, the planner
and the parameter store (``daemon.tuning`` says where each parameter is used). The
Foxglove live view (``[foxglove]``, ``daemon.foxglove_live``) is supervised the same way.

Shutdown (SIGTERM, SIGINT, or the ``stop`` event): STOPPING=1, the control loop stops,
the thruster goes neutral, the other tasks stop and the log is flushed last.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import signal
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

from daemon import sdnotify
from daemon.bus import Bus
from daemon.config import DaemonConfig
from daemon.control_loop import ControlLoop
from daemon.devices import actuator_task, compass_task, positioning_task, rc_task
from daemon.estimation import EstimatorTask
from daemon.foxglove_live import FoxgloveLive
from daemon.ground_commands import GroundCommands
from daemon.handoff import INTERNAL_TOPICS
from daemon.learner_service import LearnerService
from daemon.mavlink_link import MavlinkLink
from daemon.messages import (
    TOPICS,
    ActuatorCommand,
    DriverStatus,
    Event,
    Health,
    LoopTiming,
    Severity,
)
from daemon.mission_intake import scenario_mission
from daemon.parameters import ParameterStore
from daemon.planner_service import PlannerService
from daemon.recorder import Recorder, RecorderConfig
from daemon.tuning import config_defaults
from daemon.vehicle_commands import CommandChannel
from daemon.zenoh_link import ZenohLink

log = logging.getLogger("usv")
BACKOFF_S = (0.5, 10.0)
READY_TIMEOUT_S = 10.0
LEVELS = {Severity.INFO: logging.INFO, Severity.WARNING: logging.WARNING,
          Severity.CRITICAL: logging.CRITICAL}


def declare_topics(bus: Bus) -> None:
    """Every topic of the daemon, with its type."""
    for name, type_ in {**TOPICS, **INTERNAL_TOPICS}.items():
        bus.topic(name, type_)


@dataclass
class Supervised:
    """One task: how to start it and what to do right after it crashes."""

    name: str
    start: Callable[[], Awaitable[None]]
    on_crash: Callable[[], None] | None = None


async def supervise(bus: Bus, task: Supervised) -> None:
    """Run ``task`` forever: report every crash and restart it after a growing backoff."""
    backoff = BACKOFF_S[0]
    while True:
        started = time.monotonic()
        try:
            await task.start()
            reason = "stopped by itself"
        except asyncio.CancelledError:
            raise
        except Exception as exc:
            reason = f"{type(exc).__name__}: {exc}"
            log.exception("task %s crashed", task.name)
        if task.on_crash is not None:
            task.on_crash()
        if time.monotonic() - started > 30.0:
            backoff = BACKOFF_S[0]
        bus["events"].publish(Event(bus.clock.now_ns(), Severity.CRITICAL, "supervisor",
                                    f"task {task.name} {reason}; restarting in {backoff:g} s"))
        await asyncio.sleep(backoff)
        backoff = min(2 * backoff, BACKOFF_S[1])


async def health_task(bus: Bus, period_s: float) -> None:
    """Publish Health (drivers' status and loop timing) every period; ping the watchdog while
    the control loop ticks."""
    statuses: dict[str, DriverStatus] = {}
    sub = bus["driver_status"].subscribe(256)
    watchdog = sdnotify.watchdog_period_s()
    interval = min(period_s, watchdog) if watchdog else period_s
    last_health = 0.0
    while True:
        await asyncio.sleep(interval)
        while (item := sub.get_nowait()) is not None:
            statuses[item.value.name] = item.value
        command = bus["actuator"].latest
        ticking = command is not None and bus.clock.now_ns() - command.t_ns < 1e9
        if watchdog and ticking:
            sdnotify.notify("WATCHDOG=1")
        if time.monotonic() - last_health >= period_s:
            last_health = time.monotonic()
            timing: LoopTiming | None = bus["timing"].latest.value if bus[
                "timing"].latest else None
            bus["health"].publish(Health(
                bus.clock.now_ns(), tuple(statuses[k] for k in sorted(statuses)),
                timing.overruns if timing else 0, timing.period_ms if timing else 0.0,
                timing.late_p99_ms if timing else 0.0))


async def log_events(bus: Bus) -> None:
    """Every event to the standard logger (the journal under systemd) at its severity."""
    sub = bus["events"].subscribe(1024)
    while True:
        event = (await sub.get()).value
        log.log(LEVELS[event.severity], "[%s] %s", event.source, event.text)


async def _ready(bus: Bus) -> None:
    with contextlib.suppress(TimeoutError):
        async with asyncio.timeout(READY_TIMEOUT_S):
            await bus["actuator"].next()
    sdnotify.notify("READY=1\nSTATUS=control loop running")


async def run_daemon(config: DaemonConfig, bus: Bus | None = None,
                     stop: asyncio.Event | None = None) -> int:
    """Run the daemon until ``stop`` is set or SIGTERM/SIGINT arrives; returns the exit code."""
    bus = bus or Bus()
    loop = asyncio.get_running_loop()
    bus.bind_loop(loop)
    declare_topics(bus)
    stop = stop or asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        with contextlib.suppress(RuntimeError, ValueError):  # not the main thread
            loop.add_signal_handler(sig, stop.set)
    config.state_dir.mkdir(parents=True, exist_ok=True)
    vehicle_id = config.zenoh.vehicle_id if config.zenoh is not None else RecorderConfig.vehicle_id
    recorder = Recorder(bus, RecorderConfig(
        config.log_dir, vehicle_id=vehicle_id, origin=config.origin,
        file_max_bytes=round(config.log_file_mb * 2**20),
        budget_bytes=round(config.log_budget_mb * 2**20)))
    params = ParameterStore(config.state_dir, config_defaults(config))
    learner = LearnerService(bus, config.vessel, config.prior_std, config.state_dir, params)
    if config.mission is not None:
        bus["mission"].publish(scenario_mission(config.mission))
    started = (f"started: model after {learner.stored.missions} missions, logging to "
               f"{config.log_dir}")
    log.info("[daemon] %s", started)  # before the event logger subscribes
    bus["events"].publish(Event(bus.clock.now_ns(), Severity.INFO, "daemon", started))

    def neutral() -> None:
        bus["actuator"].publish(ActuatorCommand(bus.clock.now_ns(), 0.0, 0.0))

    running_loop: list[ControlLoop] = []  # the one running now (a crash replaces it)

    def start_control() -> Awaitable[None]:
        running_loop[:] = [ControlLoop(bus, config, params)]
        return running_loop[0].run()

    def control_crashed() -> None:
        running_loop.clear()
        neutral()

    commands = CommandChannel()
    control = Supervised("control", start_control, control_crashed)
    actuators = Supervised("actuators", lambda: actuator_task(bus, config))
    others = [
        Supervised("compass", lambda: compass_task(bus, config)),
        Supervised("positioning", lambda: positioning_task(bus, config)),
        Supervised("rc", lambda: rc_task(bus, config)),
        Supervised("estimator", lambda: EstimatorTask(bus, config).run()),
        Supervised("planner", PlannerService(bus, config.mission, config.vessel,
                                             params=params, free=config.prior_std,
                                             learning_rate_hz=config.learning_rate_hz,
                                             quadrature=config.quadrature).run),
        Supervised("learner", learner.run),
        Supervised("health", lambda: health_task(bus, config.health_period_s)),
        Supervised("commands", GroundCommands(
            bus, commands, params, lambda: running_loop[0] if running_loop else None).run),
    ]
    if config.mavlink is not None:
        mavlink = config.mavlink
        if config.mission is not None:  # the chart's obstacles are not the GCS's to clear
            charted = scenario_mission(config.mission).obstacles
            mavlink = dataclasses.replace(
                mavlink, mission=dataclasses.replace(mavlink.mission, charted=charted))
        others.append(Supervised("mavlink", lambda: MavlinkLink(bus, mavlink, commands,
                                                                params).run()))
    if config.zenoh is not None:
        zenoh = config.zenoh
        others.append(Supervised("zenoh", lambda: ZenohLink(bus, zenoh, commands,
                                                            params).run()))
    if config.foxglove is not None:
        foxglove = config.foxglove
        others.append(Supervised("foxglove", lambda: FoxgloveLive(
            bus, foxglove, config.origin, vehicle_id).run()))
    async with asyncio.TaskGroup() as group:
        recording = group.create_task(recorder.run())
        logging_events = group.create_task(log_events(bus))
        actuating = group.create_task(supervise(bus, actuators))
        running = [group.create_task(supervise(bus, t)) for t in others]
        controlling = group.create_task(supervise(bus, control))
        readiness = group.create_task(_ready(bus))
        await stop.wait()
        readiness.cancel()
        sdnotify.notify("STOPPING=1")
        bus["events"].publish(Event(bus.clock.now_ns(), Severity.INFO, "daemon", "stopping"))
        for task in (controlling, actuating, *running):
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            if task is actuating:
                bus["events"].publish(Event(bus.clock.now_ns(), Severity.INFO, "daemon",
                                            "thruster neutral"))
        await asyncio.sleep(0)  # let the event logger and the recorder take the last events
        recording.cancel()
        logging_events.cancel()
    return 0
