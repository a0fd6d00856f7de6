"""Commands from the ground to the daemon, and the daemon's answers.

Telemetry links (MAVLink, zenoh) never change the vehicle themselves: they turn what a
ground station asks into a typed command, hand it to the daemon through one
``CommandChannel`` and report the answer back in their own protocol (COMMAND_ACK,
MISSION_ACK, PARAM_VALUE, a zenoh reply). The daemon is the only task that acts.

The daemon's side, in its TaskGroup::

    while True:
        pending = await channel.next()
        match pending.command:
            case Arm(armed=armed): ...; pending.accept()   # or pending.reject("why")
            case StartMission(): ...  # answer when the plan is published or planning failed

Every command must be answered once (``accept`` or ``reject``); a link stops waiting
after its timeout and tells the ground station the daemon did not answer. Answering a
command the link stopped waiting for is harmless. ``StartMission`` and ``Replan`` may take
as long as planning does: links report "in progress" meanwhile.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from daemon.messages import Mission, Mode


@dataclass(frozen=True)
class Arm:
    """Arm (True) or disarm (False) the thruster."""

    armed: bool
    source: str = ""


@dataclass(frozen=True)
class SetMode:
    """Switch to a mode (the RC switch still wins in MANUAL)."""

    mode: Mode
    source: str = ""


@dataclass(frozen=True)
class SetMission:
    """Replace the mission (goal and obstacles); already validated by the link."""

    mission: Mission
    source: str = ""


@dataclass(frozen=True)
class ClearMission:
    """Forget the mission (no goal: AUTO is refused until one is uploaded)."""

    source: str = ""


@dataclass(frozen=True)
class StartMission:
    """Plan from the current state to the mission goal and execute (switching to AUTO)."""

    source: str = ""


@dataclass(frozen=True)
class Replan:
    """Plan again from the current state, keeping the mission."""

    source: str = ""


@dataclass(frozen=True)
class SetParameter:
    """Change one parameter of ``daemon.parameters`` (already checked against its bounds).

    On accept the link writes it to the parameter store; the daemon may refuse (for
    example while a mission runs) and the value stays as it was.
    """

    name: str
    value: float
    source: str = ""


Command = Arm | SetMode | SetMission | ClearMission | StartMission | Replan | SetParameter
"""Everything a ground station can ask of the daemon."""

LONG_RUNNING: tuple[type, ...] = (StartMission, Replan)
"""Commands whose answer waits for the planner."""


@dataclass(frozen=True)
class Reply:
    """The daemon's answer: accepted, or rejected with a one-line reason."""

    accepted: bool
    reason: str = ""


@dataclass(eq=False)
class PendingCommand:
    """A command waiting for the daemon's answer."""

    command: Command
    _reply: asyncio.Future[Reply] = field(repr=False)

    def accept(self) -> None:
        """The command was carried out (or, for StartMission/Replan, the plan is running)."""
        if not self._reply.done():
            self._reply.set_result(Reply(True))

    def reject(self, reason: str) -> None:
        """The command was refused; ``reason`` is one line a person reads."""
        if not self._reply.done():
            self._reply.set_result(Reply(False, reason))

    @property
    def answered(self) -> bool:
        """Whether the command was answered (or its sender stopped waiting)."""
        return self._reply.done()


class Admission:
    """At most ``rate`` commands a second from one link, in bursts of up to ``burst`` (a
    token bucket; thread-safe, so a zenoh callback thread can ask): a flood is refused at
    the door, before it costs the event loop, and the control loop on it, anything."""

    def __init__(self, rate: float = 50.0, burst: float = 50.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.rate, self.burst, self._clock = rate, burst, clock
        self._tokens, self._last = burst, clock()
        self._lock = threading.Lock()
        self.refused = 0

    @property
    def refusal(self) -> str:
        """The reason given to a command refused here."""
        return f"refused unread: more than {self.rate:g} commands a second"

    def admit(self) -> bool:
        """Whether one more command may go to the daemon now (else it is counted)."""
        with self._lock:
            now = self._clock()
            self._tokens = min(self.burst, self._tokens + (now - self._last) * self.rate)
            self._last = now
            if self._tokens >= 1.0:
                self._tokens -= 1.0
                return True
            self.refused += 1
            return False


class CommandChannel:
    """The queue of commands from every link to the daemon (bounded: a flood is refused)."""

    def __init__(self, maxsize: int = 32) -> None:
        self._queue: asyncio.Queue[PendingCommand] = asyncio.Queue(maxsize)

    async def submit(self, command: Command, timeout: float = 2.0) -> Reply:
        """Hand ``command`` to the daemon and wait up to ``timeout`` s for its answer."""
        future: asyncio.Future[Reply] = asyncio.get_running_loop().create_future()
        try:
            self._queue.put_nowait(PendingCommand(command, future))
        except asyncio.QueueFull:
            return Reply(False, "too many commands waiting for the daemon")
        try:
            async with asyncio.timeout(timeout):
                return await future
        except TimeoutError:
            return Reply(False, f"the daemon did not answer within {timeout:g} s")

    async def next(self) -> PendingCommand:
        """The next command that still waits for an answer (the daemon's side)."""
        while True:
            pending = await self._queue.get()
            if not pending.answered:
                return pending
