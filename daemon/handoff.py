"""In-process topics that carry computed objects between the daemon's tasks.

Unlike ``daemon.messages`` these hold numpy arrays and algorithm dataclasses (a plan and its
controllers, a maneuver's learning data), so they never leave the process: telemetry and
the log read the plain messages published beside them (PlanMessage, LearnerStatus).
"""

from __future__ import annotations

from dataclasses import dataclass

from algorithms.control import Controller
from algorithms.learning import LearningData
from algorithms.maneuvers import Plan
from daemon.messages import PlanMessage


@dataclass(frozen=True, eq=False)
class PlanReady:
    """A plan for request ``request_id`` with one controller per maneuver."""

    request_id: int
    plan: Plan
    controllers: tuple[Controller, ...]
    message: PlanMessage


@dataclass(frozen=True, eq=False)
class ManeuverData:
    """The learning data the control loop collected over one maneuver of a plan."""

    request_id: int
    index: int
    letter: str
    data: LearningData


@dataclass(frozen=True, eq=False)
class ControllerUpdate:
    """Controllers redesigned on the learned model, for maneuvers ``from_index`` onward."""

    request_id: int
    from_index: int
    controllers: tuple[Controller, ...]


@dataclass(frozen=True)
class PlannerReadiness:
    """Whether the planner worker has loaded its compiled kernels: until it has, AUTO is
    refused with ``reason`` (a first plan could otherwise wait on a compilation)."""

    ready: bool
    reason: str = "planner warming up"
    warm_up_s: float = 0.0


INTERNAL_TOPICS: dict[str, type] = {
    "plan_ready": PlanReady,  # planner service
    "planner_readiness": PlannerReadiness,  # planner service
    "maneuver_data": ManeuverData,  # control loop
    "controllers": ControllerUpdate,  # learner service
}
"""Topic name -> type of the in-process topics."""
