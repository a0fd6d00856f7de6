"""What the vehicle tells a MAVLink ground station: bus values as MAVLink messages.

This is the frame edge: the world frame (X, Y, psi counter-clockwise from X) becomes NED
with x = X, y = -Y, yaw = -psi (ARCHITECTURE.md). Each stream is a function of the latest
bus values returning the messages to send (none while its data has not arrived yet).

The vehicle presents itself as ArduPilot Rover on a boat (MAV_AUTOPILOT_ARDUPILOTMEGA,
MAV_TYPE_SURFACE_BOAT), the identity every stock ground station decodes for boats: modes
travel in HEARTBEAT.custom_mode with Rover's numbers, MANUAL = 0, HOLD = 4, AUTO = 10
(Rover's other modes, ``ROVER_MODES``, are refused by name). base_mode always has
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
from shapely.geometry import Point, Polygon

from algorithms.model import PARAM_NAMES
from daemon.bus import Bus
from daemon.messages import (
    ActuatorCommand,
    ActuatorFeedback,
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

ROVER_MODES: dict[int, str] = {0: "MANUAL", 1: "ACRO", 3: "STEERING", 4: "HOLD", 5: "LOITER",
                               6: "FOLLOW", 7: "SIMPLE", 8: "DOCK", 9: "CIRCLE", 10: "AUTO",
                               11: "RTL", 12: "SMART_RTL", 15: "GUIDED", 16: "INITIALISING"}
"""ArduPilot Rover's custom_mode names (what a GCS may ask for; only CUSTOM_MODES exist)."""

SEVERITIES: dict[Severity, int] = {
    Severity.INFO: mavlink.MAV_SEVERITY_INFO,
    Severity.WARNING: mavlink.MAV_SEVERITY_WARNING,
    Severity.CRITICAL: mavlink.MAV_SEVERITY_CRITICAL,
}

EARTH_RADIUS_M = 6378137.0
STATUSTEXT_LEN = 50

HEADING_BITS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
                | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL | mavlink.MAV_SYS_STATUS_AHRS)
"""The heading sensor (a compass-IMU) stands for the attitude sensors a GCS checks."""
SENSOR_BITS: tuple[tuple[str, int], ...] = (
    ("compass", HEADING_BITS),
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
    """STATUSTEXT messages for ``text``: one if it fits, else MAVLink 2 chunks sharing an id
    (the last one shorter than 50 bytes, empty if need be, as receivers wait for it)."""
    raw = text.encode("utf-8", "replace")[: STATUSTEXT_LEN * 8]
    if len(raw) <= STATUSTEXT_LEN:
        return [mav.statustext_encode(severity, raw)]
    pieces = [raw[k:k + STATUSTEXT_LEN] for k in range(0, len(raw), STATUSTEXT_LEN)]
    if len(pieces[-1]) == STATUSTEXT_LEN:
        pieces.append(b"")  # a receiver knows the text ended by a chunk shorter than 50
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
    """The latest value of each topic the streams read (None until published), and home."""

    def __init__(self, bus: Bus, origin: Origin | None) -> None:
        self.bus = bus
        self.origin = origin
        self._home: tuple[float, float] | None = None

    def home(self) -> tuple[float, float] | None:
        """The launch point, NED (x, y): where the boat is while disarmed, frozen from
        arming on (as ArduPilot sets home when it arms); None before the first state."""
        state: VehicleState | None = self.latest("state", VehicleState)
        mode: ModeState | None = self.latest("mode", ModeState)
        if state is not None and (self._home is None or mode is None or not mode.armed):
            x, y, _ = ned_pose(state.pose)
            self._home = (x, y)
        return self._home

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


def inside_fence(view: BusView) -> bool | None:
    """Whether the boat is inside an obstacle of the mission in force (None: no obstacles)."""
    mission: Mission | None = view.latest("mission", Mission)
    state: VehicleState | None = view.latest("state", VehicleState)
    if mission is None or not mission.obstacles:
        return None
    if state is None:
        return False
    point = Point(state.pose[0], state.pose[1])
    return any(Polygon(o.vertices).covers(point) for o in mission.obstacles)


def _sys_status(mav: mavlink.MAVLink, view: BusView, t_ms: int) -> list[Any]:
    """Sensor bits of the drivers; GEOFENCE present and enabled while obstacles are in
    force, healthy unless the boat is inside one; PREARM_CHECK healthy when an Arm command
    would be taken (HOLD, no failsafe, every driver ok)."""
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
    breach = inside_fence(view)
    if breach is not None:
        present |= mavlink.MAV_SYS_STATUS_GEOFENCE
        enabled |= mavlink.MAV_SYS_STATUS_GEOFENCE
        healthy |= 0 if breach else mavlink.MAV_SYS_STATUS_GEOFENCE
    mode: ModeState | None = view.latest("mode", ModeState)
    present |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
    enabled |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
    if (mode is not None and mode.mode is Mode.HOLD and mode.failsafe is None
            and all(d.connected and d.state == "ok" for d in health.drivers)):
        healthy |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
    return [mav.sys_status_encode(present, enabled, healthy, 0, 0, -1, -1, 0, 0,
                                  min(errors, 65535), min(health.loop_overruns, 65535), 0, 0)]


def _position_valid(view: BusView) -> VehicleState | None:
    """The state if positions are valid: an origin, a state, a positioning driver that is ok."""
    state: VehicleState | None = view.latest("state", VehicleState)
    health: Health | None = view.latest("health", Health)
    if state is None or view.origin is None or health is None:
        return None
    ok = any("position" in d.name.lower() and d.connected and d.state == "ok"
             for d in health.drivers)
    return state if ok else None


def _gps_raw(mav: mavlink.MAVLink, view: BusView, t_ms: int) -> list[Any]:
    """The position fix as GPS_RAW_INT (a 3D fix while positions are valid; the satellite
    count and DOPs are unknown, h_acc is the estimate's position sd)."""
    state = _position_valid(view)
    if state is None:
        return []
    assert view.origin is not None
    x, y, _ = ned_pose(state.pose)
    vx, vy, _ = ned_velocity(state.pose, state.nu)
    lat, lon = view.origin.to_global(x, y)
    cog = round(math.degrees(math.atan2(vy, vx)) * 100.0) % 36000
    unknown = 65535
    return [mav.gps_raw_int_encode(t_ms * 1000, mavlink.GPS_FIX_TYPE_3D_FIX, round(lat * 1e7),
                                   round(lon * 1e7), 0, unknown, unknown,
                                   round(math.hypot(vx, vy) * 100), cog, 255,
                                   h_acc=min(round(state.position_std * 1000), 2**32 - 1))]


def _home_position(mav: mavlink.MAVLink, view: BusView, t_ms: int) -> list[Any]:
    home = view.home()
    if home is None or view.origin is None:
        return []
    lat, lon = view.origin.to_global(*home)
    return [mav.home_position_encode(round(lat * 1e7), round(lon * 1e7), 0, home[0], home[1],
                                     0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, t_ms * 1000)]


def _vfr_hud(mav: mavlink.MAVLink, view: BusView, t_ms: int) -> list[Any]:
    """Speed over ground (for a boat in still water also its speed through the water),
    compass heading and the thrust command's magnitude in percent (VFR_HUD has no sign)."""
    state: VehicleState | None = view.latest("state", VehicleState)
    if state is None:
        return []
    cmd: ActuatorCommand | None = view.latest("actuator", ActuatorCommand)
    speed = math.hypot(state.nu[0], state.nu[1])
    heading = round(math.degrees(ned_pose(state.pose)[2])) % 360
    throttle = 0 if cmd is None else round(100 * min(1.0, abs(cmd.throttle)))  # astern too
    return [mav.vfr_hud_encode(speed, speed, heading, throttle, 0.0, 0.0)]


def _servo_output(mav: mavlink.MAVLink, view: BusView, t_ms: int) -> list[Any]:
    """What the output driver sent (the azimuth as slewed, not the control loop's target)."""
    cmd: ActuatorFeedback | None = view.latest("actuator_output", ActuatorFeedback)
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
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: _home_position,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: _gps_raw,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: _vfr_hud,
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
    "HOME_POSITION": 0.5,
    "GPS_RAW_INT": 2.0,
    "VFR_HUD": 4.0,
}
"""Default stream rates by message name (configurable; SET_MESSAGE_INTERVAL changes them)."""
