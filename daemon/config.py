"""The daemon's configuration (TOML), validated at start with one line per problem.

Every key has a default except the device ports; ``examples/usv.toml`` lists them all with
comments. Each problem is reported as ``FILE: key.path = value (expected ...)`` and all of
them at once, so a person fixes a file in one pass. Units are SI; keys ending in ``_deg``
are degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from shapely.geometry import Polygon

from algorithms.model import PARAM_INDEX, ModelError, VesselModel, load_vessel
from algorithms.scenario import Scenario, ScenarioError, load_scenario
from algorithms.toml_file import read_toml, unknown_keys
from daemon.errors import UserError
from daemon.foxglove_live import FoxgloveConfig
from daemon.mavlink_link import MavlinkConfig, SigningKeyError, load_signing_key
from daemon.mavlink_mission import MissionConfig
from daemon.mavlink_streams import DEFAULT_RATES_HZ, Origin
from daemon.mission_intake import (
    InvalidMissionError,
    MissionLimits,
    check_mission,
    positioning_coverage,
    scenario_mission,
)
from daemon.parameters import SPECS
from daemon.zenoh_link import ZenohConfig, ZenohConfigError, session_config
from drivers.actuators import ActuatorCalibration
from drivers.positioning import Baseline, grammar
from drivers.rc import RcConfig, SwitchThresholds
from drivers.tcm2 import HeadingFrame

FAILSAFES = ("rc_lost", "positioning_stale", "compass_stale", "covariance", "planner_failure",
             "learner_refusal")
"""Failsafe names, as config keys under [failsafe] and in ModeState.failsafe."""
ACTIONS = ("hold", "continue")
"""What a failsafe does: go to HOLD, or only report (``continue``)."""
SWITCH_MODES = ("MANUAL", "HOLD", "AUTO")
MAVLINK_URL_KINDS = ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin")
"""pymavlink connection kinds accepted in mavlink.url (a serial port is a device path)."""


CONTROL_RATE_HZ = (1.0, 100.0)
"""The control loop's rates that ``control.rate_hz`` accepts (Hz, inclusive)."""


class ConfigError(UserError):
    """A configuration file with problems; the message has one line per problem."""


@dataclass(frozen=True)
class CompassConfig:
    port: str
    heading_sigma_deg: float = 1.0
    stale_s: float = 1.0
    frame: HeadingFrame = field(default_factory=HeadingFrame)


@dataclass(frozen=True)
class PositioningConfig:
    port: str
    baseline: Baseline = field(default_factory=Baseline)
    grammar: str = "hexamite-rxc"
    stale_s: float = 3.0
    min_sigma_m: float = 0.01


@dataclass(frozen=True)
class RcSettings:
    port: str
    protocol: str = "sbus"
    config: RcConfig = field(default_factory=RcConfig)
    modes: dict[str, str] = field(
        default_factory=lambda: {"LOW": "HOLD", "MIDDLE": "MANUAL", "HIGH": "AUTO"})
    arm_hold_s: float = 1.0


@dataclass(frozen=True)
class ActuatorSettings:
    backend: str
    calibration: ActuatorCalibration
    sysfs_root: str = "/sys/class/pwm"
    chip: int = 0
    port: str = ""
    period_s: float = 0.02
    command_timeout_s: float = 0.5


@dataclass(frozen=True)
class FailsafeConfig:
    actions: dict[str, str]
    max_position_std_m: float = 1.0
    max_heading_std_deg: float = 20.0


@dataclass(frozen=True)
class DaemonConfig:
    """Everything the daemon reads at start."""

    path: Path
    vessel: VesselModel
    mission: Scenario | None
    control_rate_hz: float
    compass: CompassConfig
    positioning: PositioningConfig
    rc: RcSettings
    actuators: ActuatorSettings
    failsafe: FailsafeConfig
    prior_std: dict[str, float]
    learning_rate_hz: float
    state_dir: Path
    log_dir: Path
    health_period_s: float = 1.0
    mission_limits: MissionLimits = field(default_factory=MissionLimits)
    """What ground stations and the mission file may send, and where (``[intake]``)."""
    mavlink: MavlinkConfig | None = None
    """The MAVLink link, or None when ``[mavlink] enabled = false``."""
    zenoh: ZenohConfig | None = None
    """The zenoh link, or None when ``[zenoh] enabled = false``."""
    foxglove: FoxgloveConfig | None = None
    """The Foxglove live view, or None when ``[foxglove] enabled = false``."""
    log_file_mb: float = 32.0
    """A flight log file this long is finished and the next one started."""
    log_budget_mb: float = 1024.0
    """The most the flight logs may take in ``log_dir``: the oldest files are deleted."""

    @property
    def origin(self) -> Origin | None:
        """The world frame's latitude and longitude (``[mavlink.origin]``, read with the
        MAVLink link enabled), for the global positions of MAVLink and Foxglove."""
        return self.mavlink.origin if self.mavlink is not None else None


class _Table:
    """Reads one table, recording a line per problem instead of raising."""

    def __init__(self, data: Any, path: str, problems: list[str], where: str) -> None:
        self.path, self.problems, self.where = path, problems, where
        if not isinstance(data, dict):
            self._problem("", data, "a table")
            data = {}
        self.data: dict[str, Any] = data
        self.used: set[str] = set()

    def _key(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def _problem(self, key: str, value: Any, expected: str) -> None:
        name = self._key(key) if key else self.path or "(top level)"
        self.problems.append(f"{self.where}: {name} = {value!r} (expected {expected})")

    def table(self, key: str) -> _Table:
        self.used.add(key)
        return _Table(self.data.get(key, {}), self._key(key), self.problems, self.where)

    def number(self, key: str, default: float | None, lo: float = -math.inf,
               hi: float = math.inf, *, lo_open: bool = False) -> float:
        self.used.add(key)
        if key not in self.data:
            if default is None:
                self._problem(key, "<missing>", f"a number in {lo:g}..{hi:g}")
                return lo if math.isfinite(lo) else 0.0
            return default
        value = self.data[key]
        ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(
            value) and (value > lo if lo_open else value >= lo) and value <= hi
        if not ok:
            bound = f"> {lo:g}" if lo_open else f">= {lo:g}"
            rng = bound if hi == math.inf else f"{bound} and <= {hi:g}"
            self._problem(key, value, f"a number {rng}")
            return default if default is not None else (lo if math.isfinite(lo) else 0.0)
        return float(value)

    def integer(self, key: str, default: int, lo: int, hi: int) -> int:
        self.used.add(key)
        value = self.data.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            self._problem(key, value, f"a whole number in {lo}..{hi}")
            return default
        return value

    def string(self, key: str, default: str | None, choices: tuple[str, ...] = ()) -> str:
        self.used.add(key)
        if key not in self.data:
            if default is None:
                self._problem(key, "<missing>", "a string" if not choices else f"one of {choices}")
                return ""
            return default
        value = self.data[key]
        if not isinstance(value, str) or (choices and value not in choices) or not value:
            self._problem(key, value, f"one of {', '.join(choices)}" if choices else "a string")
            return default or ""
        return value

    def boolean(self, key: str, default: bool) -> bool:
        self.used.add(key)
        value = self.data.get(key, default)
        if not isinstance(value, bool):
            self._problem(key, value, "true or false")
            return default
        return value

    def strings(self, key: str, default: tuple[str, ...]) -> tuple[str, ...]:
        self.used.add(key)
        value = self.data.get(key, list(default))
        if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
            self._problem(key, value, "a list of strings")
            return default
        return tuple(value)

    def points(self, key: str, default: tuple, count: int) -> tuple:
        self.used.add(key)
        value = self.data.get(key, default)
        try:
            pts = tuple(tuple(float(c) for c in p) for p in value)
        except (TypeError, ValueError):
            pts = ()
        if len(pts) != count or any(len(p) != 2 or not all(map(math.isfinite, p)) for p in pts):
            self._problem(key, value, f"{count} [x, y] pairs of numbers")
            return default
        return pts

    def finish(self) -> None:
        """A problem per key that no reader asked for (with the nearest one asked for)."""
        self.problems.extend(unknown_keys(self.data, self.used, self.where, self.path))


def _bounds(parameter: str) -> tuple[float, float]:
    """A config key that seeds a parameter has that parameter's bounds."""
    spec = SPECS[parameter]
    return spec.low, spec.high


def _resolve(base: Path, text: str) -> Path:
    path = Path(text)
    return path if path.is_absolute() else base / path


def _vessel(top: _Table, base: Path, where: str) -> VesselModel | None:
    ref = top.string("vessel", "icebreaker")
    candidate = _resolve(base, ref)
    try:
        return load_vessel(candidate if candidate.suffix == ".toml" else ref)
    except ModelError as exc:
        top.problems.append(f"{where}: vessel = {ref!r} ({exc})")
        return None


def _mission(top: _Table, base: Path, where: str) -> Scenario | None:
    if "mission" not in top.data:
        top.used.add("mission")
        return None
    ref = top.string("mission", "")
    try:
        return load_scenario(_resolve(base, ref))
    except ScenarioError as exc:
        top.problems.append(f"{where}: mission = {ref!r} ({exc})")
        return None


def _rc(t: _Table) -> RcSettings:
    port = t.string("port", None)
    protocol = t.string("protocol", "sbus", ("sbus", "ppm"))
    channels = {k: t.integer(f"{k}_channel", d, 1, 16)
                for k, d in (("throttle", 3), ("azimuth", 1), ("mode", 5))}
    low = t.number("switch_low_middle_us", 1333.0, 800.0, 2200.0)
    high = t.number("switch_middle_high_us", 1667.0, 800.0, 2200.0)
    hyst = t.number("switch_hysteresis_us", 40.0, 0.0, 200.0)
    timeout = t.number("timeout_s", 0.25, *_bounds("FS_RC_TMO"))
    arm_hold = t.number("arm_hold_s", 1.0, 0.0, 10.0, lo_open=True)
    modes_t = t.table("modes")
    modes = {pos: modes_t.string(pos, d, SWITCH_MODES)
             for pos, d in (("LOW", "HOLD"), ("MIDDLE", "MANUAL"), ("HIGH", "AUTO"))}
    modes_t.finish()
    try:
        switch = SwitchThresholds(low, high, hyst)
        config = RcConfig(channels["throttle"], channels["azimuth"], channels["mode"],
                          switch=switch, timeout_s=timeout)
    except ValueError as exc:
        t.problems.append(f"{t.where}: {t.path} ({exc})")
        config = RcConfig()
    return RcSettings(port, protocol, config, modes, arm_hold)


def _actuators(t: _Table, vessel: VesselModel | None) -> ActuatorSettings:
    backend = t.string("backend", "sysfs", ("sysfs", "maestro"))
    throttle_ch = t.integer("throttle_channel", 0, 0, 23)
    azimuth_ch = t.integer("azimuth_channel", 1, 0, 23)
    sysfs_root = t.string("sysfs_root", "/sys/class/pwm")
    chip = t.integer("chip", 0, 0, 64)
    port = t.string("port", None) if backend == "maestro" else t.string("port", "-")
    period = t.number("period_s", 0.02, 0.0, 1.0, lo_open=True)
    timeout = t.number("command_timeout_s", 0.5, 0.0, 10.0, lo_open=True)
    calibration = ActuatorCalibration()
    if vessel is not None:
        try:
            calibration = ActuatorCalibration.from_limits(
                vessel.limits, throttle_channel=throttle_ch, azimuth_channel=azimuth_ch)
        except ValueError as exc:
            t.problems.append(f"{t.where}: {t.path} ({exc})")
    return ActuatorSettings(backend, calibration, sysfs_root, chip, port, period, timeout)


def _mavlink_url_ok(url: str) -> bool:
    if url.startswith("/"):
        return True
    kind, _, address = url.partition(":")
    host, _, port = address.rpartition(":")
    return (kind in MAVLINK_URL_KINDS and bool(host) and port.isdigit()
            and 0 < int(port) < 65536)


def _intake(t: _Table, baseline: Baseline) -> MissionLimits:
    """Mission limits; the operating area defaults to where the positioning gives fixes."""
    d = MissionLimits()
    payload = t.integer("max_payload_bytes", d.max_payload_bytes, 1024, 64 * 2**20)
    obstacles = t.integer("max_obstacles", d.max_obstacles, 1, 100_000)
    vertices = t.integer("max_vertices", d.max_vertices, 3, 10_000_000)
    margin = t.number("obstacle_margin_m", d.obstacle_margin_m, 0.0, 10_000.0)
    area = positioning_coverage(baseline)
    t.used.add("area")
    if "area" in t.data:
        value = t.data["area"]
        try:
            polygon = Polygon([(float(x), float(y)) for x, y in value])
            ok = polygon.is_valid and polygon.area > 0 and all(
                map(math.isfinite, polygon.bounds))
        except (TypeError, ValueError):
            ok = False
        if ok:
            area = polygon
        else:
            t._problem("area", value, "a simple polygon of 3 or more [x, y] pairs")
    return MissionLimits(payload, obstacles, vertices, area, margin)


def _mavlink(t: _Table, base: Path, limits: MissionLimits) -> MavlinkConfig | None:
    enabled = t.boolean("enabled", False)
    url = t.string("url", MavlinkConfig.url)
    if not _mavlink_url_ok(url):
        t._problem("url", url, "udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, "
                   "tcpin:HOST:PORT or a serial device path such as /dev/ttyUSB0")
    baud = t.integer("baud", MavlinkConfig.baud, 1200, 4_000_000)
    system_id = t.integer("system_id", MavlinkConfig.system_id, 1, 255)
    rates_t = t.table("rates_hz")
    rates = {name: rates_t.number(name, rate, 0.0, 100.0)
             for name, rate in DEFAULT_RATES_HZ.items()}
    rates_t.finish()
    key_file = None
    if "signing_key_file" in t.data:
        key_file = _resolve(base, t.string("signing_key_file", ""))
        if enabled:
            try:
                load_signing_key(key_file)
            except SigningKeyError as exc:
                t.problems.append(f"{t.where}: {t._key('signing_key_file')} ({exc})")
    else:
        t.used.add("signing_key_file")
    origin = None
    if "origin" in t.data:
        o = t.table("origin")
        origin = Origin(o.number("lat_deg", None, -90.0, 90.0),
                        o.number("lon_deg", None, -180.0, 180.0))
        o.finish()
    else:
        t.used.add("origin")
    if not enabled:
        return None
    return MavlinkConfig(url=url, baud=baud, system_id=system_id, rates_hz=rates,
                         signing_key_file=key_file, origin=origin,
                         mission=MissionConfig(limits=limits))


def _zenoh(t: _Table, limits: MissionLimits) -> ZenohConfig | None:
    enabled = t.boolean("enabled", False)
    vehicle_id = t.string("vehicle_id", ZenohConfig.vehicle_id)
    if any(c in vehicle_id for c in "/*$?# "):
        t._problem("vehicle_id", vehicle_id, "a name without / * $ ? # or spaces")
        vehicle_id = ZenohConfig.vehicle_id
    mode = t.string("mode", "peer", ("peer", "client"))
    listen = t.strings("listen", ZenohConfig.listen)
    connect = t.strings("connect", ())
    scouting = t.boolean("multicast_scouting", False)
    for key, endpoints in (("listen", listen), ("connect", connect)):
        for endpoint in endpoints:
            try:
                session_config(mode, (endpoint,), (), scouting)
            except ZenohConfigError:
                t._problem(key, endpoint, "endpoints <protocol>/<address>, e.g. "
                           "tcp/127.0.0.1:7447")
    if mode == "client" and not connect:
        t._problem("connect", [], "a router's endpoint in client mode")
    if not enabled:
        return None
    return ZenohConfig(vehicle_id, mode, listen, connect, scouting, mission_limits=limits)


def _foxglove(t: _Table) -> FoxgloveConfig | None:
    enabled = t.boolean("enabled", False)
    host = t.string("host", FoxgloveConfig.host)
    port = t.integer("port", FoxgloveConfig.port, 0, 65535)
    return FoxgloveConfig(host, port) if enabled else None


def config_from_dict(data: dict, path: Path) -> DaemonConfig:
    """Validate parsed config data; relative paths are resolved against the file's folder."""
    where, base, problems = str(path), path.parent, []
    top = _Table(data, "", problems, where)
    vessel = _vessel(top, base, where)
    mission = _mission(top, base, where)
    control = top.table("control")
    rate = control.number("rate_hz", 10.0, *CONTROL_RATE_HZ)
    control.finish()

    c = top.table("compass")
    compass = CompassConfig(
        c.string("port", None), c.number("heading_sigma_deg", 1.0, 0.0, 45.0, lo_open=True),
        c.number("stale_s", 1.0, *_bounds("FS_CMP_TMO")),
        HeadingFrame(c.number("mounting_offset_deg", 0.0, -360.0, 360.0),
                     c.number("declination_deg", 0.0, -180.0, 180.0),
                     c.number("x_axis_bearing_deg", 0.0, -360.0, 360.0)))
    c.finish()

    p = top.table("positioning")
    p_port = p.string("port", None)
    g = p.string("grammar", "hexamite-rxc")
    try:
        grammar(g)
    except (KeyError, ValueError) as exc:
        problems.append(f"{where}: positioning.grammar = {g!r} ({exc})")
    pilots = p.points("pilots", ((0.0, 0.0), (2.0, 0.0)), 2)
    pilot_ids = (p.integer("pilot_a_id", 1, 0, 255), p.integer("pilot_b_id", 2, 0, 255))
    side = p.string("water_side", "left", ("left", "right"))
    try:
        baseline = Baseline(pilot_ids, pilots, side,  # type: ignore[arg-type]
                            range_sigma_m=p.number("range_sigma_m", 0.01, 0.0, 1.0, lo_open=True),
                            max_range_m=p.number("max_range_m", 10.0, 0.0, 100.0, lo_open=True))
    except ValueError as exc:
        problems.append(f"{where}: positioning ({exc})")
        baseline = Baseline()
    positioning = PositioningConfig(p_port, baseline, g,
                                    p.number("stale_s", 3.0, *_bounds("FS_POS_TMO")))
    p.finish()
    i = top.table("intake")
    limits = _intake(i, baseline)
    i.finish()
    if mission is not None:
        try:
            check_mission(scenario_mission(mission), limits)
        except InvalidMissionError as exc:
            problems.append(f"{where}: mission = {top.data['mission']!r} ({exc})")

    r = top.table("rc")
    rc = _rc(r)
    r.finish()
    a = top.table("actuators")
    actuators = _actuators(a, vessel)
    a.finish()

    f = top.table("failsafe")
    actions = {name: f.string(name, "hold", ACTIONS) for name in FAILSAFES}
    failsafe = FailsafeConfig(actions, f.number("max_position_std_m", 1.0, 0.0, 100.0,
                                                lo_open=True),
                              f.number("max_heading_std_deg", 20.0, 0.0, 180.0, lo_open=True))
    f.finish()

    learning = top.table("learning")
    prior_t = learning.table("prior_std")
    prior_std = {}
    for name in list(prior_t.data):
        if name in PARAM_INDEX:
            prior_std[name] = prior_t.number(name, 0.01, 0.0, lo_open=True)
    prior_t.used.update(PARAM_INDEX)
    prior_t.finish()
    learning_rate = learning.number("rate_hz", 1.0, 0.0, 10.0, lo_open=True)
    if learning_rate > rate or not math.isclose(rate / learning_rate, round(rate / learning_rate)):
        problems.append(f"{where}: learning.rate_hz = {learning_rate:g} (expected a rate that "
                        f"divides control.rate_hz = {rate:g})")
    learning.finish()

    paths = top.table("paths")
    state_dir = _resolve(base, paths.string("state_dir", "/var/lib/usv"))
    log_dir = _resolve(base, paths.string("log_dir", "/var/log/usv"))
    log_file_mb = paths.number("log_file_mb", 32.0, 0.0, lo_open=True)
    log_budget_mb = paths.number("log_budget_mb", 1024.0, 0.0, lo_open=True)
    if log_budget_mb < log_file_mb:
        problems.append(f"{where}: paths.log_budget_mb = {log_budget_mb:g} (expected at least "
                        f"paths.log_file_mb = {log_file_mb:g})")
    paths.finish()
    health_period = top.number("health_period_s", 1.0, 0.1, 60.0)
    m = top.table("mavlink")
    mavlink = _mavlink(m, base, limits)
    m.finish()
    z = top.table("zenoh")
    zenoh = _zenoh(z, limits)
    z.finish()
    fx = top.table("foxglove")
    foxglove = _foxglove(fx)
    fx.finish()
    top.finish()
    if problems:
        raise ConfigError("\n".join(problems))
    assert vessel is not None
    return DaemonConfig(path, vessel, mission, rate, compass, positioning, rc, actuators,
                        failsafe, prior_std, learning_rate, state_dir, log_dir, health_period,
                        limits, mavlink, zenoh, foxglove, log_file_mb, log_budget_mb)


def load_config(path: str | Path) -> DaemonConfig:
    """Read and validate the daemon's TOML configuration."""
    path = Path(path)
    data = read_toml(path, "config", ConfigError)
    return config_from_dict(data, path.resolve())
