"""Errors a user can fix, reported by the CLI and the daemon as one line."""

from __future__ import annotations

from algorithms.control import ControlError
from algorithms.maneuvers import PlanError
from algorithms.model import ModelError
from algorithms.scenario import ScenarioError


class UserError(Exception):
    """Bad input from a person: a file, a key, a plan string, a command-line value.

    The message is one line that names what is wrong and where.
    """


USER_ERRORS: tuple[type[Exception], ...] = (
    UserError,
    ModelError,
    ScenarioError,
    PlanError,
    ControlError,
)
"""Exceptions whose message is meant for the person who gave the input."""
