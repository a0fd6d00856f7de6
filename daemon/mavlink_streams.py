"""What the vehicle tells a MAVLink ground station: bus values as MAVLink messages.

This is the frame edge: the world frame (X, Y, psi counter-clockwise from X) becomes NED
with x = X, y = -Y, yaw = -psi (ARCHITECTURE.md). Each stream is a function of the latest
bus values returning the messages to send (none while its data has not arrived yet).

Modes travel in HEARTBEAT.custom_mode with ArduPilot Rover's numbers, so people who know
Rover read them at once: MANUAL = 0, HOLD = 4, AUTO = 10. base_mode always has
CUSTOM_MODE_ENABLED; SAFETY_ARMED when armed; MANUAL_INPUT_ENABLED in MANUAL;
AUTO_ENABLED | GUIDED_ENABLED in AUTO. system_status is BOOT before the first mode
message, CRITICAL while a failsafe is in force, ACTIVE when armed in MANUAL or AUTO (the
thruster may drive) and STANDBY otherwise (HOLD, or disarmed).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from algorithms.model import PARAM_NAMES
from daemon.bus import Bus
from daemon.messages import (
    ActuatorCommand,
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

CUSTOM_MODES: dict[Mode, int] = {Mode.MANUAL: 0, Mode.HOLD: 4, Mode.AUTO: 10}
"""HEARTBEAT.custom_mode of each mode (ArduPilot Rover numbering)."""

MODES_BY_NUMBER: dict[int, Mode] = {v: k for k, v in CUSTOM_MODES.items()}

SEVERITIES: dict[Severity, int] = {
    Severity.INFO: mavlink.MAV_SEVERITY_INFO,
    Severity.WARNING: mavlink.MAV_SEVERITY_WARNING,
    Severity.CRITICAL: mavlink.MAV_SEVERITY_CRITICAL,
}

EARTH_RADIUS_M = 6378137.0
STATUSTEXT_LEN = 50

SENSOR_BITS: tuple[tuple[str, int], ...] = (
    ("compass", mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG),
    ("position", mavlink.MAV_SYS_STATUS_SENSOR_GPS),
    ("rc", mavlink.MAV_SYS_STATUS_SENSOR_RC_RECEIVER),
    ("actuator", mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS),
    ("output", mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS),
)
"""Driver-name fragment -> SYS_STATUS sensor bit (the first fragment found in the name)."""


def ned_pose(pose: tuple[float, float, float]) -> tuple[float, float, float]:
    """World (X, Y, psi) to NED (x, y, yaw) with yaw in (-pi, pi]."""
    x, y, psi = pose
    yaw = math.remainder(-psi, 2.0 * math.pi)
    return x, -y, yaw


def ned_velocity(pose: tuple[float, float, float],
                 nu: tuple[float, float, float]) -> tuple[float, float, float]:
    """Body velocity (u, v, r) at heading psi to NED (vx, vy, yaw rate)."""
    psi = pose[2]
    u, v, r = nu
    vx_world = u * math.cos(psi) - v * math.sin(psi)
    vy_world = u * math.sin(psi) + v * math.cos(psi)
    return vx_world, -vy_world, -r


def heartbeat_fields(mode: ModeState | None) -> tuple[int, int, int]:
    """(base_mode, custom_mode, system_status) for the mode message (see module doc)."""
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if mode is None:
        return base, CUSTOM_MODES[Mode.HOLD], mavlink.MAV_STATE_BOOT
    if mode.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if mode.mode is Mode.MANUAL:
        base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    elif mode.mode is Mode.AUTO:
        base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    if mode.failsafe is not None:
        status = mavlink.MAV_STATE_CRITICAL
    elif mode.armed and mode.mode in (Mode.MANUAL, Mode.AUTO):
        status = mavlink.MAV_STATE_ACTIVE
    else:
        status = mavlink.MAV_STATE_STANDBY
    return base, CUSTOM_MODES[mode.mode], status


def statustext_chunks(mav: mavlink.MAVLink, severity: int, text: str,
                      text_id: int) -> list[Any]:
    """STATUSTEXT messages for ``text``: one if it fits, else MAVLink 2 chunks sharing an id."""
    raw = text.encode("utf-8", "replace")[: STATUSTEXT_LEN * 8]
    if len(raw) <= STATUSTEXT_LEN:
        return [mav.statustext_encode(severity, raw)]
    pieces = [raw[k:k + STATUSTEXT_LEN] for k in range(0, len(raw), STATUSTEXT_LEN)]
    return [mav.statustext_encode(severity, p, text_id, k) for k, p in enumerate(pieces)]


@dataclass(frozen=True)
class Origin:
    """The latitude and longitude of the world frame's origin, for GLOBAL_POSITION_INT."""

    lat_deg: float
    lon_deg: float

    def to_global(self, x_ned: float, y_ned: float) -> tuple[float, float]:
        """Latitude and longitude (deg) of a local NED point (flat earth)."""
        lat = self.lat_deg + math.degrees(x_ned / EARTH_RADIUS_M)
        lon = self.lon_deg + math.degrees(
            y_ned / (EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))))
        return lat, lon

    def to_local(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """Local NED (x, y) in metres of a latitude and longitude (flat earth)."""
        x = math.radians(lat_deg - self.lat_deg) * EARTH_RADIUS_M
        y = math.radians(lon_deg - self.lon_deg) * EARTH_RADIUS_M * math.cos(
            math.radians(self.lat_deg))
        return x, y


class BusView:
    """The latest value of each topic the streams read (None until published)."""

    def __init__(self, bus: Bus, origin: Origin | None) -> None:
        self.bus = bus
        self.origin = origin

    def latest(self, name: str, type_: type) -> Any:
        """The latest value of topic ``name`` or None."""
        stamped = self.bus.topic(name, type_).latest
        return None if stamped is None else stamped.value

    def rc(self) -> Any:
        """The RC receiver's latest input (RcInput) if the daemon declared an ``rc`` topic."""
        try:
            stamped = self.bus["rc"].latest
        except KeyError:
            return None
        return None if stamped is None else stamped.value


Builder = Callable[[mavlink.MAVLink, BusView, int], list[Any]]


def _attitude(mav: mavlink.MAVLink, view: BusView, t_ms: int) -> list[Any]:
    state: VehicleState | None = view.latest("state", VehicleState)
    if state is None:
        return []
    _, _, yaw = ned_pose(state.pose)
    return [mav.attitude_encode(t_ms, 0.0, 0.0, yaw, 0.0, 0.0, -state.nu[2])]


def _local_position(mav: mavlink.MAVLink, view: BusView, t_ms: int) -> list[Any]:
    state: VehicleState | None = view.latest("state", VehicleState)
    if state is None:
        return []
    x, y, _ = ned_pose(state.pose)
    vx, vy, _ = ned_velocity(state.pose, state.nu)
    return [mav.local_position_ned_encode(t_ms, x, y, 0.0, vx, vy, 0.0)]


def _global_position(mav: mavlink.MAVLink, view: BusView, t_ms: int) -> list[Any]:
    state: VehicleState | None = view.latest("state", VehicleState)
    if state is None or view.origin is None:
        return []
    x, y, yaw = ned_pose(state.pose)
    vx, vy, _ = ned_velocity(state.pose, state.nu)
    lat, lon = view.origin.to_global(x, y)
    hdg = round(math.degrees(yaw) * 100.0) % 36000
    return [mav.global_position_int_encode(t_ms, round(lat * 1e7), round(lon * 1e7), 0, 0,
                                           round(vx * 100), round(vy * 100), 0, hdg)]


def _sys_status(mav: mavlink.MAVLink, view: BusView, t_ms: int) -> list[Any]:
    health: Health | None = view.latest("health", Health)
    if health is None:
        return []
    present = enabled = healthy = 0
    errors = 0
    for driver in health.drivers:
        bit = next((b for frag, b in SENSOR_BITS if frag in driver.name.lower()), 0)
        present |= bit
        if driver.connected:
            enabled |= bit
            if driver.state == "ok":
                healthy |= bit
        errors += driver.checksum_errors + driver.dropped_frames
    return [mav.sys_status_encode(present, enabled, healthy, 0, 0, -1, -1, 0, 0,
                                  min(errors, 65535), min(health.loop_overruns, 65535), 0, 0)]


def _servo_output(mav: mavlink.MAVLink, view: BusView, t_ms: int) -> list[Any]:
    cmd: ActuatorCommand | None = view.latest("actuator", ActuatorCommand)
    if cmd is None:
        return []
    throttle_us = round(1500 + 500 * max(-1.0, min(1.0, cmd.throttle)))
    azimuth = math.remainder(cmd.azimuth, 2.0 * math.pi)
    azimuth_us = round(1500 + 500 * azimuth / math.pi)
    return [mav.servo_output_raw_encode(t_ms * 1000, 0, throttle_us, azimuth_us,
                                        0, 0, 0, 0, 0, 0)]


SWITCH_US = {"LOW": 1000, "MIDDLE": 1500, "HIGH": 2000}


def _rc_channels(mav: mavlink.MAVLink, view: BusView, t_ms: int) -> list[Any]:
    """The pilot's inputs as nominal pulses: azimuth on 1, throttle on 3, mode switch on 5."""
    rc = view.rc()
    if rc is None:
        return []
    unused = 65535
    if not rc.signal_ok:
        return [mav.rc_channels_encode(t_ms, 0, *([unused] * 18), 0)]
    widths = [unused] * 18
    widths[0] = round(1500 + 500 * max(-1.0, min(1.0, rc.azimuth)))
    widths[2] = round(1500 + 500 * max(-1.0, min(1.0, rc.throttle)))
    widths[4] = SWITCH_US.get(rc.switch or "", unused)
    return [mav.rc_channels_encode(t_ms, 5, *widths, 255)]


def _nav_controller(mav: mavlink.MAVLink, view: BusView, t_ms: int) -> list[Any]:
    progress: ManeuverProgress | None = view.latest("progress", ManeuverProgress)
    state: VehicleState | None = view.latest("state", VehicleState)
    if progress is None or state is None:
        return []
    bearing = round(math.degrees(ned_pose(state.pose)[2]))
    dist = min(65535, max(0, round(progress.distance_to_end)))
    return [mav.nav_controller_output_encode(0.0, 0.0, bearing, bearing, dist, 0.0, 0.0,
                                             progress.cross_track_error)]


def _mission_current(mav: mavlink.MAVLink, view: BusView, t_ms: int) -> list[Any]:
    mission: Mission | None = view.latest("mission", Mission)
    mode: ModeState | None = view.latest("mode", ModeState)
    if mission is None:
        return [mav.mission_current_encode(0, 0, mavlink.MISSION_STATE_NO_MISSION)]
    running = mode is not None and mode.mode is Mode.AUTO and mode.armed
    state = mavlink.MISSION_STATE_ACTIVE if running else mavlink.MISSION_STATE_NOT_STARTED
    return [mav.mission_current_encode(0, 1, state)]


def named_values(view: BusView) -> list[tuple[str, float]]:
    """(name, value) pairs of NAMED_VALUE_FLOAT: plan Phit, maneuver, learned parameters."""
    values: list[tuple[str, float]] = []
    plan: PlanMessage | None = view.latest("plan", PlanMessage)
    if plan is not None:
        values += [("PHIT", plan.p_hit), ("PLAN_T", plan.duration), ("PLAN_COST", plan.cost)]
    progress: ManeuverProgress | None = view.latest("progress", ManeuverProgress)
    if progress is not None:
        values.append(("MNV_IDX", float(progress.index)))
    model: ModelMessage | None = view.latest("model", ModelMessage)
    if model is not None:
        values += list(zip(PARAM_NAMES, model.beta, strict=False))
        values += [(f"sd_{n}", s) for n, s in zip(PARAM_NAMES, model.std, strict=False)]
    return values


def _named_value_float(mav: mavlink.MAVLink, view: BusView, t_ms: int) -> list[Any]:
    return [mav.named_value_float_encode(t_ms, name.encode(), value)
            for name, value in named_values(view)]


STREAMS: dict[int, Builder] = {
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: _attitude,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position,
    mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: _servo_output,
    mavlink.MAVLINK_MSG_ID_RC_CHANNELS: _rc_channels,
    mavlink.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: _nav_controller,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: _mission_current,
    mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: _named_value_float,
}
"""Message id -> builder of every telemetry stream (HEARTBEAT is the link's own)."""

DEFAULT_RATES_HZ: dict[str, float] = {
    "SYS_STATUS": 1.0,
    "ATTITUDE": 10.0,
    "LOCAL_POSITION_NED": 10.0,
    "GLOBAL_POSITION_INT": 5.0,
    "SERVO_OUTPUT_RAW": 5.0,
    "RC_CHANNELS": 5.0,
    "NAV_CONTROLLER_OUTPUT": 5.0,
    "MISSION_CURRENT": 1.0,
    "NAMED_VALUE_FLOAT": 1.0,
}
"""Default stream rates by message name (configurable; SET_MESSAGE_INTERVAL changes them)."""
