"""The vehicle's MAVLink 2 link (pymavlink) over UDP or a serial radio modem.

A surface boat that stock ground stations recognise as ArduPilot Rover (MAV_TYPE_SURFACE_BOAT,
MAV_AUTOPILOT_ARDUPILOTMEGA, component MAV_COMP_ID_AUTOPILOT1), and that behaves like it
where they rely on it: HEARTBEAT at 1 Hz (modes in ``daemon.mavlink_streams``), the
telemetry streams at configurable rates (REQUEST_MESSAGE and SET_MESSAGE_INTERVAL
honoured), STATUSTEXT for every bus event, the mission protocol
(``daemon.mavlink_mission``), the parameter protocol (``daemon.mavlink_params``) and
COMMAND_LONG / COMMAND_INT with COMMAND_ACK:

* MAV_CMD_COMPONENT_ARM_DISARM (param1 1 arm, 0 disarm) -> Arm
* MAV_CMD_DO_SET_MODE (param1 base mode with CUSTOM_MODE_ENABLED, param2 Rover's custom
  mode, param3 0) and SET_MODE: HOLD -> SetMode; AUTO -> StartMission, answered without
  IN_PROGRESS (a mode change is not expected to send it; MAVSDK reads it as BUSY) within
  MODE_ANSWER_S: DENIED with the reason if the daemon refuses AUTO (no mission, disarmed,
  failsafe, RC in MANUAL...) or planning fails by then, ACCEPTED once the plan runs or,
  if it is still being computed, when AUTO is entered, with the plan's outcome as a
  STATUSTEXT ("AUTO: the plan is running" / "AUTO ended: why"); a client's
  retransmissions wait for that one answer; any
  other Rover mode (RTL, LOITER, GUIDED...) or a PX4-style sub mode in param3 is DENIED
  with a STATUSTEXT naming it.
* MAV_CMD_MISSION_START -> StartMission (in AUTO: ACCEPTED, the mission already runs;
  MAVSDK sends it after its AUTO mode change);  MAV_CMD_USER_1 (31010) "re-plan" -> Replan.
  Both answer MAV_RESULT_IN_PROGRESS (after 0.1 s, then each second) while the planner
  works, then ACCEPTED or DENIED.
* MAV_CMD_DO_PAUSE_CONTINUE: param1 0 -> HOLD, 1 -> StartMission (a fresh plan from here).
* MAV_CMD_NAV_RETURN_TO_LAUNCH: DENIED with the reason (see ``RTL_REFUSAL``).
* MAV_CMD_GET_HOME_POSITION: HOME_POSITION (the launch point, ``BusView.home``).

Every refusal's reason is the daemon's own (the mode manager's, the planner's), relayed in
the STATUSTEXT "Command refused: ..." sent with the DENIED COMMAND_ACK.

Commands go to the daemon through ``daemon.vehicle_commands.CommandChannel``; the link
changes nothing itself. Nothing blocks the event loop: the socket or serial port is
non-blocking and read from ``loop.add_reader``. Malformed input is counted
(``LinkCounters``), logged once and otherwise ignored.

Signing: with ``signing_key_file`` set, outgoing messages are signed and every incoming
message must carry a valid signature, except HEARTBEAT and RADIO_STATUS (as ArduPilot
does, so a radio's own frames pass); refused messages are counted in
``counters.signature_refused``.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import logging
import math
import os
import stat
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from daemon.atomic_file import write_atomically
from daemon.bus import Bus
from daemon.errors import UserError
from daemon.mavlink_mission import MissionConfig, MissionProtocol
from daemon.mavlink_params import ParamProtocol
from daemon.mavlink_streams import (
    DEFAULT_RATES_HZ,
    MODES_BY_NUMBER,
    ROVER_MODES,
    SEVERITIES,
    STREAMS,
    BusView,
    Origin,
    heartbeat_fields,
    statustext_chunks,
)
from daemon.messages import Event, Mode, ModeState
from daemon.parameters import ParameterStore
from daemon.vehicle_commands import (
    LONG_RUNNING,
    Admission,
    Arm,
    CommandChannel,
    Replan,
    SetMode,
    StartMission,
)

log = logging.getLogger(__name__)

MAV_CMD_REPLAN = mavlink.MAV_CMD_USER_1
"""The project's re-plan command (no standard one exists)."""
RTL_REFUSAL = ("RTL is not supported: the planner flies the uploaded mission only; upload a "
               "mission to the launch point and start it")
GROUND_MODES = "HOLD or AUTO (MANUAL is the RC switch's)"

UNSIGNED_ALLOWED = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT,
                              mavlink.MAVLINK_MSG_ID_RADIO_STATUS})
MIN_INTERVAL_US = 10_000
READ_BATCH = 32
"""Messages handled per wake-up of the reader (more wait for the next loop iteration, so a
burst cannot hold the control loop past its deadline)."""
FIRST_PROGRESS_S = 0.1
PROGRESS_PERIOD_S = 1.0
MODE_ANSWER_S = 1.0
"""A mode change is answered within this long (clients such as MAVSDK give up after 2 s)."""
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
PROTOCOL_MESSAGES = frozenset({"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM",
                               "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
                               "MISSION_REQUEST", "MISSION_CLEAR_ALL"})
PARAM_MESSAGES = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"})
STREAM_IDS = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in DEFAULT_RATES_HZ}


class SigningKeyError(UserError):
    """A signing key file that is missing, readable by others or not 32 bytes."""


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte signing key of a passphrase: its SHA-256, the rule of MAVProxy's
    ``signing key`` / ``signing setup``."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def write_signing_key(path: Path, passphrase: str) -> None:
    """Write the passphrase's key as 64 hex digits, readable by its owner only (0600)."""
    if not passphrase:
        raise SigningKeyError("the signing passphrase is empty")
    write_atomically(path, key_from_passphrase(passphrase).hex() + "\n")


def load_signing_key(path: Path) -> bytes:
    """The 32-byte key from ``path`` (raw bytes or 64 hex digits), readable only by its owner."""
    try:
        info = path.stat()
        data = path.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"signing key {path}: {exc.strerror}") from None
    if info.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise SigningKeyError(f"signing key {path} is accessible by group or others "
                              "(chmod 600 it)")
    if len(data) == 32:
        return data
    try:
        key = bytes.fromhex(data.decode("ascii").strip())
    except (UnicodeDecodeError, ValueError):
        key = b""
    if len(key) != 32:
        raise SigningKeyError(f"signing key {path} must be 32 bytes or 64 hex digits")
    return key


@dataclass(frozen=True)
class MavlinkConfig:
    """Where the link talks, who it is, its stream rates and signing."""

    url: str = "udpout:127.0.0.1:14550"
    baud: int = 57600
    system_id: int = 1
    component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    rates_hz: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_RATES_HZ))
    signing_key_file: Path | None = None
    origin: Origin | None = None
    mission: MissionConfig = field(default_factory=MissionConfig)
    command_timeout_s: float = 2.0
    plan_timeout_s: float = 120.0

    def __post_init__(self) -> None:
        if not 1 <= self.system_id <= 255:
            raise UserError(f"mavlink.system_id: {self.system_id} is not in 1..255")
        for name, rate in self.rates_hz.items():
            if name not in STREAM_IDS:
                raise UserError(f"mavlink.rates_hz.{name}: unknown stream; "
                                f"expected one of {', '.join(STREAM_IDS)}")
            if not 0.0 <= rate <= 1e6 / MIN_INTERVAL_US:
                raise UserError(f"mavlink.rates_hz.{name}: {rate} Hz is not in 0..100")


@dataclass
class LinkCounters:
    """What the link saw and did; malformed or refused input only moves these."""

    received: int = 0
    bad_data: int = 0
    signature_refused: int = 0
    handler_errors: int = 0
    commands_accepted: int = 0
    commands_refused: int = 0
    sent: int = 0
    send_errors: int = 0
    refused_ids: dict[int, int] = field(default_factory=dict)


class MavlinkLink:
    """One MAVLink link attached to the bus; start ``run()`` in the daemon's TaskGroup."""

    def __init__(self, bus: Bus, config: MavlinkConfig, commands: CommandChannel,
                 params: ParameterStore) -> None:
        self.bus = bus
        self.config = config
        self.commands = commands
        self.counters = LinkCounters()
        self.view = BusView(bus, config.origin)
        self._intervals: dict[int, float | None] = {mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0}
        for name, msg_id in STREAM_IDS.items():
            rate = config.rates_hz.get(name, DEFAULT_RATES_HZ[name])
            self._intervals[msg_id] = 1.0 / rate if rate > 0 else None
        self._reschedule = asyncio.Event()
        self._t0_ns = bus.clock.now_ns()
        self._text_id = 0
        self._tasks: set[asyncio.Task[None]] = set()
        self._answering: set[tuple[Any, ...]] = set()
        self._key = (None if config.signing_key_file is None
                     else load_signing_key(config.signing_key_file))
        self.conn: Any = None
        self.mav: Any = None
        self.mission: MissionProtocol | None = None
        self.admission = Admission()
        self.params_protocol: ParamProtocol | None = None
        self._params = params

    # -- connection -------------------------------------------------------------------

    def _open(self) -> None:
        if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":
            os.environ["MAVLINK20"] = "1"  # pymavlink reads it when it loads a dialect
            mavutil.set_dialect(mavutil.current_dialect)
        url = self.config.url
        kwargs: dict[str, Any] = {"source_system": self.config.system_id,
                                  "source_component": self.config.component_id}
        if not url.startswith(("udp", "tcp")):
            kwargs["baud"] = self.config.baud
        self.conn = mavutil.mavlink_connection(url, **kwargs)
        if hasattr(self.conn, "port") and hasattr(self.conn.port, "write_timeout"):
            self.conn.port.write_timeout = 0
        self.mav = self.conn.mav
        if self._key is not None:
            self.conn.setup_signing(self._key, sign_outgoing=True,
                                    allow_unsigned_callback=self._allow_unsigned)
        self.mission = MissionProtocol(self, self.bus, self.commands, self.config.mission,
                                       self.config.origin, self.view)
        self.params_protocol = ParamProtocol(self, self._params, self.commands,
                                             self.config.command_timeout_s)

    def _allow_unsigned(self, _mav: Any, msg_id: int) -> bool:
        if msg_id in UNSIGNED_ALLOWED:
            return True
        self.counters.signature_refused += 1
        self.counters.refused_ids[msg_id] = self.counters.refused_ids.get(msg_id, 0) + 1
        return False

    async def run(self) -> None:
        """Open the port and serve until cancelled; the port is closed on every exit path."""
        self._open()
        loop = asyncio.get_running_loop()
        events = self.bus.topic("events", Event).subscribe()
        fd = self.conn.fd
        loop.add_reader(fd, self._on_readable)
        log.info("MAVLink on %s as system %d%s", self.config.url, self.config.system_id,
                 ", signed" if self._key else "")
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._streams())
                tg.create_task(self._statustexts(events))
        finally:
            loop.remove_reader(fd)
            events.close()
            for task in self._tasks:
                task.cancel()
            self.conn.close()

    def send(self, message: Any) -> None:
        """Send one message (dropped and counted if the port cannot take it now)."""
        try:
            self.mav.send(message)
            self.counters.sent += 1
        except OSError:
            self.counters.send_errors += 1

    def say(self, severity: int, text: str) -> None:
        """A STATUSTEXT now (chunked if longer than 50 characters)."""
        self._text_id = self._text_id % 65535 + 1
        for message in statustext_chunks(self.mav, severity, text, self._text_id):
            self.send(message)

    def _spawn(self, coro: Any) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    # -- input ------------------------------------------------------------------------

    def _on_readable(self) -> None:
        for _ in range(READ_BATCH):
            try:
                msg = self.conn.recv_msg()
            except Exception as exc:  # pymavlink raises on some malformed input
                self.counters.bad_data += 1
                log.debug("unparseable MAVLink input: %s", exc)
                continue
            if msg is None:
                return
            try:
                self._dispatch(msg)
            except Exception:
                self.counters.handler_errors += 1
                log.exception("MAVLink %s ignored", msg.get_type())
                self.say(mavlink.MAV_SEVERITY_WARNING, f"Ignored malformed {msg.get_type()}")

    def _for_us(self, msg: Any) -> bool:
        system = getattr(msg, "target_system", 0)
        component = getattr(msg, "target_component", 0)
        return (system in (0, self.config.system_id)
                and component in (0, self.config.component_id))

    def _dispatch(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.counters.bad_data += 1
            return
        self.counters.received += 1
        if msg.get_srcSystem() == self.config.system_id or not self._for_us(msg):
            return
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._command(msg)
        elif kind == "SET_MODE":
            self._set_mode(msg, None, msg.base_mode, msg.custom_mode)
        elif kind in PROTOCOL_MESSAGES:
            assert self.mission is not None
            self.mission.handle(msg)
        elif kind in PARAM_MESSAGES:
            assert self.params_protocol is not None
            self.params_protocol.handle(msg)

    # -- commands ---------------------------------------------------------------------

    def _ack(self, msg: Any, command: int, result: int, progress: int = 0) -> None:
        self.send(self.mav.command_ack_encode(command, result, progress, 0,
                                              msg.get_srcSystem(), msg.get_srcComponent()))

    def _command(self, msg: Any) -> None:
        command = msg.command
        if not self.admission.admit():  # a flood: refused before it costs the loop more
            self._ack(msg, command, mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
            return
        p1, p2 = msg.param1, msg.param2
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if p1 not in (0.0, 1.0):
                self._refuse(msg, command, mavlink.MAV_RESULT_DENIED,
                             f"arm param1 must be 0 or 1, not {p1}")
                return
            self._spawn(self._submit(msg, command, Arm(p1 == 1.0, "mavlink")))
        elif command == mavlink.MAV_CMD_DO_SET_MODE:
            if msg.param3 != 0.0:
                self._refuse(msg, command, mavlink.MAV_RESULT_DENIED,
                             f"set mode param3 {msg.param3:g} (a PX4 sub mode) is not used: "
                             "this boat takes ArduPilot Rover mode numbers in param2")
                return
            self._set_mode(msg, command, p1, p2)
        elif command == mavlink.MAV_CMD_MISSION_START:
            if self._in_auto():
                self.counters.commands_accepted += 1
                self.say(mavlink.MAV_SEVERITY_INFO, "Mission already running (AUTO); "
                         f"command {MAV_CMD_REPLAN} re-plans from here")
                self._ack(msg, command, mavlink.MAV_RESULT_ACCEPTED)
                return
            self._spawn(self._submit(msg, command, StartMission("mavlink")))
        elif command == mavlink.MAV_CMD_DO_PAUSE_CONTINUE:
            if p1 not in (0.0, 1.0):
                self._refuse(msg, command, mavlink.MAV_RESULT_DENIED,
                             f"pause/continue param1 must be 0 or 1, not {p1}")
                return
            self._spawn(self._submit(msg, command, StartMission("mavlink") if p1 == 1.0
                                     else SetMode(Mode.HOLD, "mavlink")))
        elif command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._refuse(msg, command, mavlink.MAV_RESULT_DENIED, RTL_REFUSAL)
        elif command == mavlink.MAV_CMD_GET_HOME_POSITION:
            self._request_message(msg, command, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        elif command == MAV_CMD_REPLAN:
            self._spawn(self._submit(msg, command, Replan("mavlink")))
        elif command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            self._request_message(msg, command, p1)
        elif command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self.send(self._autopilot_version())
            self._ack(msg, command, mavlink.MAV_RESULT_ACCEPTED)
        elif command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._set_interval(msg, command, p1, p2)
        elif command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            self._get_interval(msg, command, p1)
        else:
            self._ack(msg, command, mavlink.MAV_RESULT_UNSUPPORTED)

    def _refuse(self, msg: Any, command: int, result: int, reason: str) -> None:
        self.counters.commands_refused += 1
        log.warning("command %d refused: %s", command, reason)
        self.say(mavlink.MAV_SEVERITY_WARNING, f"Command refused: {reason}")
        self._ack(msg, command, result)

    def _set_mode(self, msg: Any, command: int | None, base: float, custom: float) -> None:
        command_id = mavlink.MAV_CMD_DO_SET_MODE if command is None else command
        if not math.isfinite(base) or not math.isfinite(custom):
            self._refuse(msg, command_id, mavlink.MAV_RESULT_DENIED, "mode is not a number")
            return
        if not int(base) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self._refuse(msg, command_id, mavlink.MAV_RESULT_DENIED,
                         "set mode needs MAV_MODE_FLAG_CUSTOM_MODE_ENABLED")
            return
        number = int(custom) if custom == int(custom) else -1
        mode = MODES_BY_NUMBER.get(number)
        if mode is None:
            name = ROVER_MODES.get(number, f"custom mode {custom:g}")
            reason = RTL_REFUSAL if name == "RTL" else (
                f"{name} is not a mode of this boat; ask for {GROUND_MODES}")
            self._refuse(msg, command_id, mavlink.MAV_RESULT_DENIED, reason)
            return
        if mode is Mode.AUTO and not self._in_auto():
            request: Any = StartMission("mavlink")
        else:
            request = SetMode(mode, "mavlink")
        self._spawn(self._submit(msg, command_id, request, progress=False))

    def _in_auto(self) -> bool:
        mode = self.view.latest("mode", ModeState)
        return mode is not None and mode.mode is Mode.AUTO

    async def _submit(self, msg: Any, command: int, request: Any, progress: bool = True) -> None:
        """Hand ``request`` to the daemon and acknowledge its answer; a retransmission of a
        command still being answered (same sender, command and parameters) waits for that
        answer instead of asking twice."""
        key = (msg.get_srcSystem(), msg.get_srcComponent(), command,
               *(getattr(msg, f, None) for f in ("param1", "param2", "param3", "custom_mode")))
        if key in self._answering:
            return
        self._answering.add(key)
        try:
            await self._answer(msg, command, request, progress)
        finally:
            self._answering.discard(key)

    async def _answer(self, msg: Any, command: int, request: Any, progress: bool) -> None:
        """The COMMAND_ACK(s) of one command. A planning command reports IN_PROGRESS until
        the plan runs; a mode change (``progress`` False) reports none: if the daemon has not
        refused it within MODE_ANSWER_S, AUTO is entered and the plan is being computed, so
        it is ACCEPTED then and the plan's outcome follows as a STATUSTEXT."""
        long_running = isinstance(request, LONG_RUNNING)
        timeout = self.config.plan_timeout_s if long_running else self.config.command_timeout_s
        answer = asyncio.ensure_future(self.commands.submit(request, timeout))
        wait_s = FIRST_PROGRESS_S
        while long_running and progress and not answer.done():
            await asyncio.wait({answer}, timeout=wait_s)
            if not answer.done():
                self._ack(msg, command, mavlink.MAV_RESULT_IN_PROGRESS, 255)
            wait_s = PROGRESS_PERIOD_S
        if long_running and not progress:
            await asyncio.wait({answer}, timeout=MODE_ANSWER_S)
            if not answer.done():
                self.counters.commands_accepted += 1
                self.say(mavlink.MAV_SEVERITY_INFO, "AUTO: planning, the outcome follows")
                self._ack(msg, command, mavlink.MAV_RESULT_ACCEPTED)
                reply = await answer
                self.say(*((mavlink.MAV_SEVERITY_INFO, "AUTO: the plan is running")
                           if reply.accepted else
                           (mavlink.MAV_SEVERITY_WARNING, f"AUTO ended: {reply.reason}")))
                return
        reply = await answer
        if reply.accepted:
            self.counters.commands_accepted += 1
            self._ack(msg, command, mavlink.MAV_RESULT_ACCEPTED, 100 if long_running else 0)
        else:
            self._refuse(msg, command, mavlink.MAV_RESULT_DENIED, reply.reason)

    def _autopilot_version(self) -> Any:
        return self.mav.autopilot_version_encode(
            CAPABILITIES, 0x00010000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
            self.config.system_id)

    def _build(self, msg_id: int) -> list[Any]:
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            mode = self.view.latest("mode", ModeState)
            base, custom, status = heartbeat_fields(mode)
            return [self.mav.heartbeat_encode(mavlink.MAV_TYPE_SURFACE_BOAT,
                                              mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, custom,
                                              status)]
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return [self._autopilot_version()]
        t_ms = ((self.bus.clock.now_ns() - self._t0_ns) // 1_000_000) & 0xFFFFFFFF
        return STREAMS[msg_id](self.mav, self.view, t_ms)

    def _request_message(self, msg: Any, command: int, p1: float) -> None:
        known = set(STREAMS) | {mavlink.MAVLINK_MSG_ID_HEARTBEAT,
                                mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION}
        msg_id = int(p1) if math.isfinite(p1) and p1 == int(p1) else -1
        if msg_id not in known:
            self._ack(msg, command, mavlink.MAV_RESULT_UNSUPPORTED)
            return
        messages = self._build(msg_id)
        if not messages:
            self._ack(msg, command, mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
            return
        self._ack(msg, command, mavlink.MAV_RESULT_ACCEPTED)
        for message in messages:
            self.send(message)

    def _set_interval(self, msg: Any, command: int, p1: float, p2: float) -> None:
        msg_id = int(p1) if math.isfinite(p1) and p1 == int(p1) else -1
        if msg_id not in STREAMS or not math.isfinite(p2):
            self._ack(msg, command, mavlink.MAV_RESULT_UNSUPPORTED
                      if msg_id not in STREAMS else mavlink.MAV_RESULT_DENIED)
            return
        if p2 == -1:
            interval = None
        elif p2 == 0:
            name = next(n for n, i in STREAM_IDS.items() if i == msg_id)
            rate = DEFAULT_RATES_HZ[name]
            interval = 1.0 / rate if rate > 0 else None
        elif p2 >= MIN_INTERVAL_US:
            interval = p2 / 1e6
        else:
            self._ack(msg, command, mavlink.MAV_RESULT_DENIED)
            return
        self._intervals[msg_id] = interval
        self._reschedule.set()
        self._ack(msg, command, mavlink.MAV_RESULT_ACCEPTED)

    def _get_interval(self, msg: Any, command: int, p1: float) -> None:
        msg_id = int(p1) if math.isfinite(p1) and p1 == int(p1) else -1
        if msg_id not in self._intervals:
            self._ack(msg, command, mavlink.MAV_RESULT_UNSUPPORTED)
            return
        interval = self._intervals[msg_id]
        self._ack(msg, command, mavlink.MAV_RESULT_ACCEPTED)
        self.send(self.mav.message_interval_encode(
            msg_id, -1 if interval is None else round(interval * 1e6)))

    # -- output -----------------------------------------------------------------------

    async def _streams(self) -> None:
        loop = asyncio.get_running_loop()
        due: dict[int, float] = {}
        while True:
            now = loop.time()
            for msg_id, interval in self._intervals.items():
                if interval is None:
                    due.pop(msg_id, None)
                    continue
                next_due = due.setdefault(msg_id, now)
                if next_due <= now:
                    for message in self._build(msg_id):
                        self.send(message)
                    due[msg_id] = max(next_due + interval, now)
            wait = min(due.values(), default=now + 1.0) - loop.time()
            self._reschedule.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(max(wait, 0.0)):
                    await self._reschedule.wait()

    async def _statustexts(self, events: Any) -> None:
        while True:
            event: Event = (await events.get()).value
            self.say(SEVERITIES[event.severity], f"{event.source}: {event.text}")
