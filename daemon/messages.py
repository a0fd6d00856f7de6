"""The bus's message types and topic names: the contract between the daemon's tasks.

Telemetry (MAVLink, zenoh), the MCAP recorder and the ground station read these; only
the task named beside a topic publishes it. Units are SI and radians, frames the
thesis's (X, Y, psi counter-clockwise from X); conversions happen only at the edges.
Every message is a frozen dataclass of plain numbers, strings, tuples and nested
messages, so it converts to JSON with ``dataclasses.asdict`` (arrays as tuples).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum


class Mode(StrEnum):
    """Vehicle modes (A.5: the RC's three-position switch selects them)."""

    MANUAL = "MANUAL"
    HOLD = "HOLD"
    AUTO = "AUTO"


class Severity(StrEnum):
    """Event severity, mapped to MAV_SEVERITY at the MAVLink edge."""

    INFO = "INFO"
    WARNING = "WARNING"
    CRITICAL = "CRITICAL"


@dataclass(frozen=True)
class VehicleState:
    """A state estimate at ``t_ns``: pose, body velocity, covariance.

    On ``estimate`` it is the estimator's output at its last fused measurement; on
    ``state`` that estimate predicted to a control tick by the control loop (stamped with
    the tick, one per period: the control-rate state telemetry and logs show). ``cov`` is
    6x6 row-major over [X, Y, psi, u, v, r] and the standard deviations are from it; the
    rejected counts are the measurements the innovation gate refused since start.
    """

    t_ns: int
    pose: tuple[float, float, float]
    nu: tuple[float, float, float]
    cov: tuple[float, ...] = ()
    position_std: float = 0.0
    heading_std: float = 0.0
    heading_rejected: int = 0
    position_rejected: int = 0


@dataclass(frozen=True)
class ModeState:
    """Mode, arming and the failsafe in force (None when none is)."""

    t_ns: int
    mode: Mode
    armed: bool
    failsafe: str | None = None


@dataclass(frozen=True)
class ActuatorCommand:
    """What the control loop asks of the thruster: throttle -1..1 and the azimuth (rad) the
    output driver slews the servo toward."""

    t_ns: int
    throttle: float
    azimuth: float
    tau: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class DriverStatus:
    """One driver's health as published beside its data (see drivers.common.DriverHealth)."""

    name: str
    connected: bool
    state: str
    rate_hz: float
    last_good_ns: int | None
    checksum_errors: int = 0
    resyncs: int = 0
    dropped_frames: int = 0
    reconnects: int = 0
    detail: str = ""
    """What keeps the device from working, one line naming its port ("" while it works)."""


@dataclass(frozen=True)
class Health:
    """Every driver's status and the control loop's timing."""

    t_ns: int
    drivers: tuple[DriverStatus, ...]
    loop_overruns: int = 0
    loop_period_ms: float = 0.0
    loop_jitter_p99_ms: float = 0.0


@dataclass(frozen=True)
class Event:
    """Something a person should know: a mode change, a failsafe, a refused update."""

    t_ns: int
    severity: Severity
    source: str
    text: str


@dataclass(frozen=True)
class Obstacle:
    """A polygon in the world frame, vertices (x, y)."""

    vertices: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class Mission:
    """A goal and the obstacles around it, from a ground station or a scenario file."""

    goal: tuple[float, float]
    goal_tolerance: float
    obstacles: tuple[Obstacle, ...] = ()
    source: str = ""
    speed: float | None = None
    """The nominal speed U to plan with (m/s; a MAVLink DO_CHANGE_SPEED), None: NOM_U's."""


@dataclass(frozen=True)
class PlanMessage:
    """A plan the planner produced, published before it is executed."""

    t_ns: int
    plan: str
    plan_json: str
    duration: float
    p_hit: float
    cost: float
    iterations: int = 0
    wall_time_s: float = 0.0
    mean_path: tuple[tuple[float, float], ...] = ()
    cross_track_std: tuple[float, ...] = ()
    request_id: int = 0
    planner: str = ""
    uncertain: tuple[str, ...] = ()
    """The free parameters planned with their uncertainty (Algorithm 11), in beta's order."""
    uncertain_sd: tuple[float, ...] = ()
    """Their standard deviations when the plan was made (the learned model's)."""
    end_sd: tuple[float, ...] = ()
    """Their standard deviations predicted at the plan's end (the learning it plans)."""
    p_hit_known: float | None = None
    """With uncertain parameters: Phit were the model known (the estimate alone)."""


@dataclass(frozen=True)
class ManeuverProgress:
    """Where the executor is in the current plan."""

    t_ns: int
    index: int
    letter: str
    tau: float
    cross_track_error: float
    distance_to_end: float


@dataclass(frozen=True)
class ModelMessage:
    """The model in force: estimate, standard deviations, missions learned, alpha history."""

    t_ns: int
    beta: tuple[float, ...]
    std: tuple[float, ...]
    missions: int = 0
    alpha: tuple[float, ...] = field(default_factory=tuple)
    covariance: tuple[float, ...] = ()
    """The 10x10 covariance, row-major (empty: diagonal, ``std`` squared)."""


@dataclass(frozen=True)
class HeadingMeasurement:
    """A compass heading in the project's frame (rad), stamped on arrival."""

    t_ns: int
    psi: float
    pitch: float | None = None
    roll: float | None = None


@dataclass(frozen=True)
class PositionFix:
    """A position fix in the world frame (m) with its 2x2 covariance (row-major)."""

    t_ns: int
    xy: tuple[float, float]
    cov: tuple[float, float, float, float]


@dataclass(frozen=True)
class RcInput:
    """The pilot's sticks (-1..1) and mode switch ("LOW", "MIDDLE", "HIGH"), or why not."""

    t_ns: int
    signal_ok: bool
    throttle: float = 0.0
    azimuth: float = 0.0
    switch: str | None = None
    reason: str = ""


@dataclass(frozen=True)
class ActuatorFeedback:
    """What the output driver sent: throttle -1..1 and the slewed azimuth (rad)."""

    t_ns: int
    throttle: float
    azimuth: float
    fresh_command: bool


@dataclass(frozen=True)
class PlanRequest:
    """A request to plan from a pose and velocity to the mission goal; newer ids win."""

    t_ns: int
    request_id: int
    start: tuple[float, float, float]
    start_nu: tuple[float, float, float]


@dataclass(frozen=True)
class PlanFailure:
    """A planning request that produced no plan, and why (one line)."""

    t_ns: int
    request_id: int
    reason: str


@dataclass(frozen=True)
class LearnerStatus:
    """The learner after one maneuver: the estimate in force and a refusal reason, if any."""

    t_ns: int
    request_id: int
    maneuver: int
    letter: str
    samples: int
    beta: tuple[float, ...]
    std: tuple[float, ...]
    refused: str | None = None


@dataclass(frozen=True)
class MissionResult:
    """How a plan's execution ended: reached the goal or not, and where."""

    t_ns: int
    request_id: int
    reached: bool
    distance_to_goal: float
    duration: float
    timeouts: int = 0
    reason: str = ""


@dataclass(frozen=True)
class LoopTiming:
    """The control loop's timing since start: period, wake-up lateness, overruns (ms)."""

    t_ns: int
    ticks: int
    overruns: int
    period_ms: float
    late_p50_ms: float
    late_p99_ms: float
    late_max_ms: float


TOPICS: dict[str, type] = {
    "state": VehicleState,  # control loop: the estimate predicted to each tick
    "estimate": VehicleState,  # estimator, per fused measurement
    "mode": ModeState,  # modes & failsafes
    "actuator": ActuatorCommand,  # control loop
    "health": Health,  # supervisor
    "events": Event,  # anyone
    "mission": Mission,  # telemetry / commands
    "plan": PlanMessage,  # planner service
    "progress": ManeuverProgress,  # control loop (plan executor)
    "model": ModelMessage,  # learner service
    "heading": HeadingMeasurement,  # compass driver
    "position": PositionFix,  # positioning driver
    "rc": RcInput,  # RC receiver driver
    "actuator_output": ActuatorFeedback,  # actuator driver
    "plan_request": PlanRequest,  # control loop (on entering AUTO)
    "plan_failure": PlanFailure,  # planner service
    "learner": LearnerStatus,  # learner service
    "mission_result": MissionResult,  # control loop (plan executor)
    "timing": LoopTiming,  # control loop
    "driver_status": DriverStatus,  # every driver, beside its data
}
"""Topic name -> message type. Declare with ``bus.topic(name, TOPICS[name])``."""
