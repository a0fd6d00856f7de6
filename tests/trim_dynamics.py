"""The icebreaker's trims at the thesis's nominal U and R, with their error dynamics under
the LQR (3.52, 3.61), for tests of the prediction's building blocks."""

from __future__ import annotations

import numpy as np

from algorithms.control import design_controller
from algorithms.error_stats import ManeuverDynamics, maneuver_dynamics
from algorithms.maneuvers import POSITION_FEEDBACK, Trim, trim_library
from algorithms.model import load_vessel

VESSEL = load_vessel("icebreaker")
TRIMS = trim_library(VESSEL, 0.15, np.radians(9.0))


def trim_dynamics(letter: str) -> tuple[Trim, ManeuverDynamics]:
    """Trim ``letter`` and its closed-loop error dynamics."""
    trim = TRIMS[letter]
    ctrl = design_controller(VESSEL, trim.nu, letter in POSITION_FEEDBACK)
    return trim, maneuver_dynamics(VESSEL, ctrl, VESSEL.W_nu)
