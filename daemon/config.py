"""The daemon's configuration (TOML), validated at start with one line per problem.

The file's format is declared once, below, as msgspec Structs: each key's type, bounds and
default (``examples/usv.toml`` lists them all with comments; a test holds it to these
declarations). Adding a key is one line in its section's Struct. Every key has a default
except the device ports. Each problem is reported as ``FILE: key.path = value (expected
...)``, an unknown key with the nearest valid one, all of them at once
(``algorithms.toml_file.decode``), so a person fixes a file in one pass; what a type cannot
say (a loadable vessel, a learning rate that divides the control rate) is checked after.
Units are SI; keys ending in ``_deg`` are degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, ClassVar, Literal

import msgspec
from msgspec import Meta
from shapely.geometry import Polygon

from algorithms.model import PARAM_NAMES, ModelError, VesselModel, load_vessel
from algorithms.scenario import Scenario, ScenarioError, load_scenario
from algorithms.toml_file import decode, problem, read_toml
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
from drivers.rc import PROTOCOLS, RcConfig, SwitchThresholds
from drivers.tcm2 import HeadingFrame

FAILSAFES = ("rc_lost", "positioning_stale", "compass_stale", "covariance", "planner_failure",
             "learner_refusal")
"""Failsafe names, as config keys under [failsafe] and in ModeState.failsafe."""
Action = Literal["hold", "continue"]
"""What a failsafe does: go to HOLD, or only report (``continue``)."""
SwitchMode = Literal["MANUAL", "HOLD", "AUTO"]
MAVLINK_URL_KINDS = ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin")
"""pymavlink connection kinds accepted in mavlink.url (a serial port is a device path)."""


CONTROL_RATE_HZ = (1.0, 100.0)
"""The control loop's rates that ``control.rate_hz`` accepts (Hz, inclusive)."""


class ConfigError(UserError):
    """A configuration file with problems; the message has one line per problem."""


def _in(low: float, high: float = math.inf, *, open_low: bool = False) -> Meta:
    """A number's bounds (inclusive unless ``open_low``)."""
    return Meta(**{"gt" if open_low else "ge": low}, **({} if high == math.inf else {"le": high}))


def _tunable(parameter: str) -> Meta:
    """A key that seeds a parameter has that parameter's bounds."""
    return _in(SPECS[parameter].low, SPECS[parameter].high)


Port = Annotated[str, Meta(min_length=1)]
Text = Annotated[str, Meta(min_length=1)]
Channel = Annotated[int, Meta(ge=1, le=16)]
Output = Annotated[int, Meta(ge=0, le=23)]
Pulse = Annotated[float, _in(800.0, 2200.0)]
Degrees = Annotated[float, _in(-360.0, 360.0)]
Rate = Annotated[float, _in(0.0, 100.0)]
Points = tuple[tuple[float, float], ...]
Endpoints = tuple[Text, ...]


class _Section(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """A table of the file: unknown keys are errors, values as declared."""


class ControlSection(_Section):
    rate_hz: Annotated[float, _in(*CONTROL_RATE_HZ)] = 10.0


class CompassConfig(_Section):
    port: Port
    heading_sigma_deg: Annotated[float, _in(0.0, 45.0, open_low=True)] = 1.0
    stale_s: Annotated[float, _tunable("FS_CMP_TMO")] = SPECS["FS_CMP_TMO"].default
    mounting_offset_deg: Degrees = 0.0
    declination_deg: Annotated[float, _in(-180.0, 180.0)] = 0.0
    x_axis_bearing_deg: Degrees = 0.0

    @property
    def frame(self) -> HeadingFrame:
        return HeadingFrame(self.mounting_offset_deg, self.declination_deg,
                            self.x_axis_bearing_deg)


class PositioningConfig(_Section):
    port: Port
    grammar: Text = "hexamite-rxc"
    pilots: Annotated[Points, Meta(min_length=2, max_length=2,
                                   description="2 [x, y] pairs of numbers")] = (
        (0.0, 0.0), (2.0, 0.0))
    pilot_a_id: Annotated[int, Meta(ge=0, le=255)] = 1
    pilot_b_id: Annotated[int, Meta(ge=0, le=255)] = 2
    water_side: Literal["left", "right"] = "left"
    range_sigma_m: Annotated[float, _in(0.0, 1.0, open_low=True)] = 0.01
    max_range_m: Annotated[float, _in(0.0, 100.0, open_low=True)] = 10.0
    stale_s: Annotated[float, _tunable("FS_POS_TMO")] = SPECS["FS_POS_TMO"].default
    min_sigma_m: ClassVar[float] = 0.01
    """The smallest position error the estimator assumes of a fix (m)."""

    @property
    def baseline(self) -> Baseline:
        return Baseline((self.pilot_a_id, self.pilot_b_id), self.pilots, self.water_side,
                        range_sigma_m=self.range_sigma_m, max_range_m=self.max_range_m)


class IntakeSection(_Section):
    max_payload_bytes: Annotated[int, Meta(ge=1024, le=64 * 2**20)] = (
        MissionLimits.max_payload_bytes)
    max_obstacles: Annotated[int, Meta(ge=1, le=100_000)] = MissionLimits.max_obstacles
    max_vertices: Annotated[int, Meta(ge=3, le=10_000_000)] = MissionLimits.max_vertices
    obstacle_margin_m: Annotated[float, _in(0.0, 10_000.0)] = MissionLimits.obstacle_margin_m
    area: Annotated[Points, Meta(min_length=3, description=(
        "a simple polygon of 3 or more [x, y] pairs"))] | None = None


class RcModes(_Section):
    """What each position of the mode switch selects."""

    LOW: SwitchMode = "HOLD"
    MIDDLE: SwitchMode = "MANUAL"
    HIGH: SwitchMode = "AUTO"


class RcSettings(_Section):
    port: Port
    protocol: Literal[PROTOCOLS] = "sbus"  # type: ignore[valid-type]
    throttle_channel: Channel = 3
    azimuth_channel: Channel = 1
    mode_channel: Channel = 5
    switch_low_middle_us: Pulse = 1333.0
    switch_middle_high_us: Pulse = 1667.0
    switch_hysteresis_us: Annotated[float, _in(0.0, 200.0)] = 40.0
    timeout_s: Annotated[float, _tunable("FS_RC_TMO")] = SPECS["FS_RC_TMO"].default
    arm_hold_s: Annotated[float, _in(0.0, 10.0, open_low=True)] = 1.0
    modes: RcModes = RcModes()

    @property
    def config(self) -> RcConfig:
        return RcConfig(self.throttle_channel, self.azimuth_channel, self.mode_channel,
                        switch=SwitchThresholds(self.switch_low_middle_us,
                                                self.switch_middle_high_us,
                                                self.switch_hysteresis_us),
                        timeout_s=self.timeout_s)


class ActuatorSettings(_Section):
    backend: Literal["sysfs", "maestro"] = "sysfs"
    sysfs_root: Text = "/sys/class/pwm"
    chip: Annotated[int, Meta(ge=0, le=64)] = 0
    port: Port | None = None
    """The Maestro's serial port (required with ``backend = "maestro"``)."""
    throttle_channel: Output = 0
    azimuth_channel: Output = 1
    period_s: Annotated[float, _in(0.0, 1.0, open_low=True)] = 0.02
    command_timeout_s: Annotated[float, _in(0.0, 10.0, open_low=True)] = 0.5


FailsafeConfig = msgspec.defstruct(
    "FailsafeConfig",
    [*((name, Action, "hold") for name in FAILSAFES),
     ("max_position_std_m", Annotated[float, _in(0.0, 100.0, open_low=True)], 1.0),
     ("max_heading_std_deg", Annotated[float, _in(0.0, 180.0, open_low=True)], 20.0)],
    bases=(_Section,), namespace={
        "actions": property(lambda self: {name: getattr(self, name) for name in FAILSAFES})},
    module=__name__)
"""[failsafe]: an action per failsafe (``actions``, by name) and the covariance limits."""

PriorStd = msgspec.defstruct(
    "PriorStd", [(name, Annotated[float, _in(0.0, open_low=True)] | None, None)
                 for name in PARAM_NAMES], bases=(_Section,), module=__name__)
"""[learning.prior_std]: the free parameters and their a priori standard deviations."""


class LearningSection(_Section):
    rate_hz: Annotated[float, _in(0.0, 10.0, open_low=True)] = 1.0
    quadrature: Annotated[int, Meta(ge=0, le=8)] = 2
    """Gauss-Hermite points per free parameter the planner integrates the learned
    uncertainty over (Algorithm 11); 0 plans as if the model were known."""
    prior_std: PriorStd = PriorStd()  # type: ignore[valid-type]


class PathsSection(_Section):
    state_dir: Text = "/var/lib/usv"
    log_dir: Text = "/var/log/usv"
    log_file_mb: Annotated[float, _in(0.0, open_low=True)] = 32.0
    """A flight log file this long is finished and the next one started."""
    log_budget_mb: Annotated[float, _in(0.0, open_low=True)] = 1024.0
    """The most the flight logs may take in ``log_dir``: the oldest files are deleted."""


class OriginSection(_Section):
    lat_deg: Annotated[float, _in(-90.0, 90.0)]
    lon_deg: Annotated[float, _in(-180.0, 180.0)]


MavlinkRates = msgspec.defstruct(
    "MavlinkRates", [(name, Rate, hz) for name, hz in DEFAULT_RATES_HZ.items()],
    bases=(_Section,), module=__name__)
"""[mavlink.rates_hz]: each stream's rate (0: only on REQUEST_MESSAGE)."""


class MavlinkSection(_Section):
    enabled: bool = False
    url: Text = MavlinkConfig.url
    baud: Annotated[int, Meta(ge=1200, le=4_000_000)] = MavlinkConfig.baud
    system_id: Annotated[int, Meta(ge=1, le=255)] = MavlinkConfig.system_id
    rates_hz: MavlinkRates = MavlinkRates()  # type: ignore[valid-type]
    signing_key_file: Text | None = None
    origin: OriginSection | None = None


class ZenohSection(_Section):
    enabled: bool = False
    vehicle_id: Annotated[str, Meta(pattern=r"^[^/*$?# ]+$", description=(
        "a name without / * $ ? # or spaces"))] = ZenohConfig.vehicle_id
    mode: Literal["peer", "client"] = "peer"
    listen: Endpoints = ZenohConfig.listen
    connect: Endpoints = ZenohConfig.connect
    multicast_scouting: bool = ZenohConfig.multicast_scouting


class FoxgloveSection(_Section):
    enabled: bool = False
    host: Text = FoxgloveConfig.host
    port: Annotated[int, Meta(ge=0, le=65535)] = FoxgloveConfig.port


class DaemonFile(_Section):
    """The whole file, as written (``examples/usv.toml``)."""

    compass: CompassConfig
    positioning: PositioningConfig
    rc: RcSettings
    vessel: Text = "icebreaker"
    mission: Text | None = None
    health_period_s: Annotated[float, _in(0.1, 60.0)] = 1.0
    control: ControlSection = ControlSection()
    intake: IntakeSection = IntakeSection()
    actuators: ActuatorSettings = ActuatorSettings()
    failsafe: FailsafeConfig = FailsafeConfig()  # type: ignore[valid-type]
    learning: LearningSection = LearningSection()
    paths: PathsSection = PathsSection()
    mavlink: MavlinkSection = MavlinkSection()
    zenoh: ZenohSection = ZenohSection()
    foxglove: FoxgloveSection = FoxgloveSection()


@dataclass(frozen=True)
class DaemonConfig:
    """Everything the daemon reads at start: the file's sections (``file``) and what they
    name or imply (the vessel, the mission, the links' settings), relative paths resolved
    against the file's folder."""

    path: Path
    file: DaemonFile
    vessel: VesselModel
    mission: Scenario | None
    calibration: ActuatorCalibration
    """The outputs' calibration: the vessel's azimuth sweep and slew rate on the channels."""
    mission_limits: MissionLimits
    """What ground stations and the mission file may send, and where (``[intake]``)."""
    mavlink: MavlinkConfig | None = None
    """The MAVLink link, or None when ``[mavlink] enabled = false``."""
    zenoh: ZenohConfig | None = None
    """The zenoh link, or None when ``[zenoh] enabled = false``."""
    foxglove: FoxgloveConfig | None = None
    """The Foxglove live view, or None when ``[foxglove] enabled = false``."""

    compass = property(lambda self: self.file.compass)
    positioning = property(lambda self: self.file.positioning)
    rc = property(lambda self: self.file.rc)
    actuators = property(lambda self: self.file.actuators)
    failsafe = property(lambda self: self.file.failsafe)
    learning = property(lambda self: self.file.learning)
    control_rate_hz = property(lambda self: self.file.control.rate_hz)
    learning_rate_hz = property(lambda self: self.file.learning.rate_hz)
    quadrature = property(lambda self: self.file.learning.quadrature)
    health_period_s = property(lambda self: self.file.health_period_s)
    state_dir = property(lambda self: _resolve(self.path.parent, self.file.paths.state_dir))
    log_dir = property(lambda self: _resolve(self.path.parent, self.file.paths.log_dir))
    log_file_mb = property(lambda self: self.file.paths.log_file_mb)
    log_budget_mb = property(lambda self: self.file.paths.log_budget_mb)

    @property
    def prior_std(self) -> dict[str, float]:
        """The free parameters' a priori standard deviations, by name."""
        prior = self.file.learning.prior_std
        return {name: sd for name in PARAM_NAMES if (sd := getattr(prior, name)) is not None}

    @property
    def origin(self) -> Origin | None:
        """The world frame's latitude and longitude (``[mavlink.origin]``, read with the
        MAVLink link enabled), for the global positions of MAVLink and Foxglove."""
        return self.mavlink.origin if self.mavlink is not None else None


def _resolve(base: Path, text: str) -> Path:
    path = Path(text)
    return path if path.is_absolute() else base / path


def _mavlink_url_ok(url: str) -> bool:
    if url.startswith("/"):
        return True
    kind, _, address = url.partition(":")
    host, _, port = address.rpartition(":")
    return (kind in MAVLINK_URL_KINDS and bool(host) and port.isdigit()
            and 0 < int(port) < 65536)


class _Checks:
    """What the types cannot say, checked on the decoded file: one line per problem."""

    def __init__(self, where: str, base: Path) -> None:
        self.where, self.base, self.problems = where, base, []

    def bad(self, key: str, value: object, expected: str) -> None:
        self.problems.append(problem(self.where, key, value, expected))

    def failed(self, key: str, why: object) -> None:
        self.problems.append(f"{self.where}: {key} ({why})")

    def vessel(self, ref: str) -> VesselModel | None:
        candidate = _resolve(self.base, ref)
        try:
            return load_vessel(candidate if candidate.suffix == ".toml" else ref)
        except ModelError as exc:
            self.failed(f"vessel = {ref!r}", exc)
            return None

    def mission(self, ref: str | None) -> Scenario | None:
        if ref is None:
            return None
        try:
            return load_scenario(_resolve(self.base, ref))
        except ScenarioError as exc:
            self.failed(f"mission = {ref!r}", exc)
            return None

    def devices(self, f: DaemonFile) -> None:
        try:
            grammar(f.positioning.grammar)
        except (KeyError, ValueError) as exc:
            self.failed(f"positioning.grammar = {f.positioning.grammar!r}", exc)
        for key, build in (("positioning", lambda: f.positioning.baseline),
                           ("rc", lambda: f.rc.config)):
            try:
                build()
            except ValueError as exc:
                self.failed(key, exc)
        if f.actuators.backend == "maestro" and f.actuators.port is None:
            self.bad("actuators.port", "<missing>", "a string")

    def calibration(self, a: ActuatorSettings, vessel: VesselModel | None) -> ActuatorCalibration:
        if vessel is not None:
            try:
                return ActuatorCalibration.from_limits(
                    vessel.limits, throttle_channel=a.throttle_channel,
                    azimuth_channel=a.azimuth_channel)
            except ValueError as exc:
                self.failed("actuators", exc)
        return ActuatorCalibration()

    def limits(self, i: IntakeSection, baseline: Baseline) -> MissionLimits:
        """Mission limits; the operating area defaults to where the positioning gives fixes."""
        area = positioning_coverage(baseline)
        if i.area is not None:
            polygon = Polygon(i.area)
            if polygon.is_valid and polygon.area > 0:
                area = polygon
            else:
                self.bad("intake.area", [list(p) for p in i.area],
                         "a simple polygon of 3 or more [x, y] pairs")
        return MissionLimits(i.max_payload_bytes, i.max_obstacles, i.max_vertices, area,
                             i.obstacle_margin_m)

    def learning(self, f: DaemonFile) -> None:
        rate, learning_rate = f.control.rate_hz, f.learning.rate_hz
        if learning_rate > rate or not math.isclose(rate / learning_rate,
                                                    round(rate / learning_rate)):
            self.failed(f"learning.rate_hz = {learning_rate:g}", "expected a rate that "
                        f"divides control.rate_hz = {rate:g}")

    def mavlink(self, m: MavlinkSection, limits: MissionLimits) -> MavlinkConfig | None:
        if not _mavlink_url_ok(m.url):
            self.bad("mavlink.url", m.url, "udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, "
                     "tcpin:HOST:PORT or a serial device path such as /dev/ttyUSB0")
        key_file = None if m.signing_key_file is None else _resolve(self.base,
                                                                    m.signing_key_file)
        if m.enabled and key_file is not None:
            try:
                load_signing_key(key_file)
            except SigningKeyError as exc:
                self.failed("mavlink.signing_key_file", exc)
        if not m.enabled:
            return None
        origin = None if m.origin is None else Origin(m.origin.lat_deg, m.origin.lon_deg)
        return MavlinkConfig(url=m.url, baud=m.baud, system_id=m.system_id,
                             rates_hz=msgspec.structs.asdict(m.rates_hz),
                             signing_key_file=key_file, origin=origin,
                             mission=MissionConfig(limits=limits))

    def zenoh(self, z: ZenohSection, limits: MissionLimits) -> ZenohConfig | None:
        for key, endpoints in (("listen", z.listen), ("connect", z.connect)):
            for endpoint in endpoints:
                try:
                    session_config(z.mode, (endpoint,), (), z.multicast_scouting)
                except ZenohConfigError:
                    self.bad(f"zenoh.{key}", endpoint, "endpoints <protocol>/<address>, e.g. "
                             "tcp/127.0.0.1:7447")
        if z.mode == "client" and not z.connect:
            self.bad("zenoh.connect", [], "a router's endpoint in client mode")
        if not z.enabled:
            return None
        return ZenohConfig(z.vehicle_id, z.mode, z.listen, z.connect, z.multicast_scouting,
                           mission_limits=limits)


def config_from_dict(data: dict, path: Path) -> DaemonConfig:
    """Validate parsed config data; relative paths are resolved against the file's folder."""
    where = str(path)
    file, problems = decode(data, DaemonFile, where)
    if file is None:
        raise ConfigError("\n".join(problems))
    checks = _Checks(where, path.parent)
    vessel = checks.vessel(file.vessel)
    mission = checks.mission(file.mission)
    checks.devices(file)
    checks.learning(file)
    try:
        baseline = file.positioning.baseline
    except ValueError:
        baseline = Baseline()
    limits = checks.limits(file.intake, baseline)
    if mission is not None:
        try:
            check_mission(scenario_mission(mission), limits)
        except InvalidMissionError as exc:
            checks.failed(f"mission = {file.mission!r}", exc)
    calibration = checks.calibration(file.actuators, vessel)
    mavlink = checks.mavlink(file.mavlink, limits)
    zenoh = checks.zenoh(file.zenoh, limits)
    fx = file.foxglove
    foxglove = FoxgloveConfig(fx.host, fx.port) if fx.enabled else None
    paths = file.paths
    if paths.log_budget_mb < paths.log_file_mb:
        checks.problems.append(f"{where}: paths.log_budget_mb = {paths.log_budget_mb:g} "
                               f"(expected at least paths.log_file_mb = {paths.log_file_mb:g})")
    problems += checks.problems
    if problems:
        raise ConfigError("\n".join(problems))
    assert vessel is not None
    return DaemonConfig(path, file, vessel, mission, calibration, limits, mavlink, zenoh,
                        foxglove)


def load_config(path: str | Path) -> DaemonConfig:
    """Read and validate the daemon's TOML configuration."""
    path = Path(path)
    data = read_toml(path, "config", ConfigError)
    return config_from_dict(data, path.resolve())
