"""Payloads only the telemetry links carry: status snapshots, command requests and replies.

They are encoded like the bus messages (``daemon.schemas``: JSON with a version field),
so a ground station decodes them with the same ``decode``.
"""

from __future__ import annotations

from dataclasses import dataclass

from daemon.messages import (
    Event,
    Health,
    ManeuverProgress,
    Mission,
    Mode,
    ModeState,
    VehicleState,
)


@dataclass(frozen=True)
class VehicleStatus:
    """The answer of ``usv/<id>/status``: everything a ground station shows of a vehicle."""

    vehicle_id: str
    t_ns: int
    mode: ModeState | None
    state: VehicleState | None
    progress: ManeuverProgress | None
    p_hit: float | None
    health: Health | None
    mission: Mission | None
    last_events: tuple[Event, ...] = ()


@dataclass(frozen=True)
class ModeRequest:
    """The payload of ``usv/<id>/cmd/mode``."""

    mode: Mode


@dataclass(frozen=True)
class ArmRequest:
    """The payload of ``usv/<id>/cmd/arm``: true arms, false disarms."""

    armed: bool


@dataclass(frozen=True)
class ParameterRequest:
    """The payload of ``usv/<id>/cmd/param``."""

    name: str
    value: float


@dataclass(frozen=True)
class CommandReply:
    """The reply to every ``usv/<id>/cmd/...`` query."""

    command: str
    accepted: bool
    reason: str = ""


@dataclass(frozen=True)
class ParameterValue:
    """One parameter with its bounds and meaning."""

    name: str
    value: float
    low: float
    high: float
    description: str


@dataclass(frozen=True)
class ParameterTable:
    """The answer of ``usv/<id>/params``."""

    vehicle_id: str
    parameters: tuple[ParameterValue, ...]
