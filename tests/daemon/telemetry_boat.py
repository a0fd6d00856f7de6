"""A small vehicle for the telemetry tests: publishes on a real bus and answers commands.

It stands where the daemon will: state at the control rate (driving toward the goal in
AUTO), mode and health messages, events, a plan after a short "planning" delay, and an
answer to every command of ``daemon.vehicle_commands`` with the daemon's rules (no
mission start without a mission or disarmed, no parameter change while a mission runs).

``python tests/daemon/telemetry_boat.py --ids a,b --connect tcp/127.0.0.1:PORT`` runs
boats with their zenoh links (and ``--mcap DIR`` a recorder) in a process of its own until
SIGTERM; it prints "ready" once every link is up.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import signal
from pathlib import Path

from daemon.bus import Bus
from daemon.messages import (
    ActuatorCommand,
    DriverStatus,
    Event,
    Health,
    ManeuverProgress,
    Mission,
    Mode,
    ModelMessage,
    ModeState,
    PlanMessage,
    Severity,
    VehicleState,
)
from daemon.parameters import ParameterStore
from daemon.vehicle_commands import (
    Arm,
    ClearMission,
    CommandChannel,
    PendingCommand,
    Replan,
    SetMission,
    SetMode,
    SetParameter,
    StartMission,
)

SPEED = 0.5


class Boat:
    """The in-test vehicle; ``missions`` records every mission it accepted."""

    def __init__(self, bus: Bus, commands: CommandChannel, rate_hz: float = 10.0,
                 plan_delay_s: float = 0.3) -> None:
        self.bus = bus
        self.commands = commands
        self.rate_hz = rate_hz
        self.plan_delay_s = plan_delay_s
        self.pose = [0.0, 0.0, 0.3]
        self.mode = ModeState(bus.clock.now_ns(), Mode.HOLD, False)
        self.missions: list[Mission] = []
        self.handled: list[object] = []

    def _event(self, text: str, severity: Severity = Severity.INFO) -> None:
        self.bus.topic("events", Event).publish(
            Event(self.bus.clock.now_ns(), severity, "boat", text))

    def _set_mode(self, mode: Mode, armed: bool) -> None:
        self.mode = ModeState(self.bus.clock.now_ns(), mode, armed)
        self.bus.topic("mode", ModeState).publish(self.mode)

    async def run(self) -> None:
        """Publish and serve until cancelled."""
        self._set_mode(Mode.HOLD, False)
        self.bus.topic("model", ModelMessage).publish(ModelMessage(
            self.bus.clock.now_ns(), tuple(0.1 * k for k in range(10)), (0.01,) * 10, 2))
        self.bus.topic("plan", PlanMessage).publish(PlanMessage(
            self.bus.clock.now_ns(), "", "{}", 0.0, 0.0, 0.0))
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._drive())
            tg.create_task(self._serve())

    async def _drive(self) -> None:
        period = 1.0 / self.rate_hz
        loop = asyncio.get_running_loop()
        t_next = loop.time()
        tick = 0
        while True:
            u = 0.0
            mission = self.missions[-1] if self.missions else None
            if self.mode.mode is Mode.AUTO and self.mode.armed and mission is not None:
                dx, dy = mission.goal[0] - self.pose[0], mission.goal[1] - self.pose[1]
                distance = math.hypot(dx, dy)
                if distance <= mission.goal_tolerance:
                    self._event("goal reached")
                    self._set_mode(Mode.HOLD, self.mode.armed)
                else:
                    u = SPEED
                    self.pose[2] = math.atan2(dy, dx)
                    self.pose[0] += u * period * math.cos(self.pose[2])
                    self.pose[1] += u * period * math.sin(self.pose[2])
                    self.bus.topic("progress", ManeuverProgress).publish(ManeuverProgress(
                        self.bus.clock.now_ns(), 0, "c", 0.0, 0.01, distance))
            now = self.bus.clock.now_ns()
            self.bus.topic("state", VehicleState).publish(
                VehicleState(now, (self.pose[0], self.pose[1], self.pose[2]), (u, 0.0, 0.0)))
            self.bus.topic("actuator", ActuatorCommand).publish(
                ActuatorCommand(now, u / SPEED * 0.5, 0.0))
            if tick % round(self.rate_hz) == 0:
                self.bus.topic("health", Health).publish(Health(now, (
                    DriverStatus("compass", True, "ok", 8.0, now),
                    DriverStatus("positioning", True, "ok", 1.75, now))))
            tick += 1
            t_next += period
            await asyncio.sleep(max(0.0, t_next - loop.time()))

    async def _plan(self) -> None:
        await asyncio.sleep(self.plan_delay_s)
        mission = self.missions[-1]
        path = ((self.pose[0], self.pose[1]), mission.goal)
        self.bus.topic("plan", PlanMessage).publish(PlanMessage(
            self.bus.clock.now_ns(), "c", "{}", 10.0, 0.012, 10.1,
            mean_path=path, cross_track_std=(0.1, 0.2)))

    async def _serve(self) -> None:
        while True:
            pending = await self.commands.next()
            self.handled.append(pending.command)
            await self._handle(pending)

    async def _handle(self, pending: PendingCommand) -> None:
        match pending.command:
            case Arm(armed=armed):
                self._set_mode(self.mode.mode, armed)
                self._event("armed" if armed else "disarmed")
                pending.accept()
            case SetMode(mode=mode):
                if mode is Mode.AUTO and not self.missions:
                    pending.reject("no mission")
                    return
                if mode is Mode.AUTO:
                    await self._plan()
                self._set_mode(mode, self.mode.armed)
                self._event(f"mode {mode.value}")
                pending.accept()
            case SetMission(mission=mission):
                self.missions.append(mission)
                self._event(f"mission to {mission.goal} from {mission.source}")
                pending.accept()
            case ClearMission():
                self.missions.clear()
                pending.accept()
            case StartMission() | Replan():
                if not self.missions:
                    pending.reject("no mission")
                elif not self.mode.armed:
                    pending.reject("not armed")
                else:
                    await self._plan()
                    self._set_mode(Mode.AUTO, True)
                    pending.accept()
            case SetParameter(name=name):
                if self.mode.mode is Mode.AUTO and self.mode.armed:
                    pending.reject(f"{name} cannot change while a mission runs")
                else:
                    pending.accept()


async def _main(args: argparse.Namespace) -> None:
    from daemon.recorder import Recorder, RecorderConfig
    from daemon.zenoh_link import ZenohConfig, ZenohLink

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    loop.add_signal_handler(signal.SIGTERM, stop.set)
    loop.add_signal_handler(signal.SIGINT, stop.set)
    listen = tuple(args.listen.split(",")) if args.listen else ()
    connect = tuple(args.connect.split(",")) if args.connect else ()
    async with asyncio.TaskGroup() as tg:
        tasks = []
        for k, vid in enumerate(args.ids.split(",")):
            bus = Bus()
            bus.bind_loop(loop)
            commands = CommandChannel()
            tasks.append(tg.create_task(Boat(bus, commands, args.rate).run()))
            own = listen if k == 0 else ("tcp/127.0.0.1:0",)  # each peer reachable
            config = ZenohConfig(vid, listen=own, connect=connect + (listen if k > 0 else ()))
            tasks.append(tg.create_task(ZenohLink(bus, config, commands,
                                                  ParameterStore(None)).run()))
            if args.mcap:
                recorder = Recorder(bus, RecorderConfig(Path(args.mcap), vid))
                tasks.append(tg.create_task(recorder.run()))
        await asyncio.sleep(args.settle)
        print("ready", flush=True)
        await stop.wait()
        for task in tasks:
            task.cancel()


def main() -> None:
    """Run boats until SIGTERM (for tests that need the vehicle in another process)."""
    parser = argparse.ArgumentParser()
    parser.add_argument("--ids", default="usv1")
    parser.add_argument("--listen", default="")
    parser.add_argument("--connect", default="")
    parser.add_argument("--rate", type=float, default=10.0)
    parser.add_argument("--mcap", default="")
    parser.add_argument("--settle", type=float, default=0.5)
    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(_main(parser.parse_args()))


if __name__ == "__main__":
    main()
