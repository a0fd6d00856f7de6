"""Planning scenarios (thesis 3.1): start, goal, obstacles, nominal U and R, and the vessel.

A scenario is a TOML file::

    name = "eccbaw"
    vessel = "icebreaker"            # built-in vessel name, or a path relative to this file
    noise_scale = 0.1                # multiplies the vessel's process noise intensity
    start = [0.0, 0.0, 0.0]          # X (m), Y (m), heading (deg, counter-clockwise from X)
    goal = [6.0, -1.0]               # X, Y (m)
    goal_tolerance = 0.5             # m
    nominal_speed = 0.15             # U, m/s
    nominal_yaw_rate_deg = 9.0       # R, deg/s
    trim_duration = 5.0              # s
    mean_force = [0.0, 0.0]          # optional (fU, fV) of the true environment
    actuator = "limited"             # the default; "ideal": no thrust limit, no servo slew

    [[obstacles]]
    polygon = [[2.0, 1.0], [4.0, 1.0], [4.0, 3.0], [2.0, 3.0]]

The default actuator is the vessel file's (limited thrust, slewing servo): the one the
planner's saturation report, ``usv predict``, ``usv mc`` and ``usv sitl`` all use.
``"ideal"`` is the thesis's idealisation, kept only as an explicit comparison (SITL cannot
fly it: its thruster twin has the vessel's limits).

Reading it is parsing and validation only (this module does no other I/O): every problem
is a ScenarioError naming the file and key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from shapely.geometry import Polygon

from algorithms.maneuvers import Plan, PlanItem, Trim, build_plan, trim_library
from algorithms.model import PARAM_INDEX, ActuatorLimits, ModelError, VesselModel, load_vessel
from algorithms.toml_file import check_keys, read_toml

KEYS = ("name", "vessel", "noise_scale", "start", "goal", "goal_tolerance", "nominal_speed",
        "nominal_yaw_rate_deg", "trim_duration", "mean_force", "actuator", "obstacles")
"""The keys of a scenario file; any other is an error (with the nearest of these)."""
OBSTACLE_KEYS = ("polygon",)

ACTUATORS = ("limited", "ideal")
IDEAL_LIMITS = ActuatorLimits(np.inf, np.pi, np.inf)
"""The thesis's actuator: any force, in any direction, at once."""


class ScenarioError(ValueError):
    """A scenario file that cannot be read or does not describe a planning problem."""


@dataclass(frozen=True)
class Scenario:
    """A planning problem and the vessel that solves it."""

    name: str
    vessel: VesselModel
    start: np.ndarray
    goal: tuple[float, float]
    goal_tolerance: float
    U: float
    R: float
    trim_duration: float
    obstacles: tuple[Polygon, ...]
    actuator: str = "limited"
    """One of ACTUATORS: "limited" flies the vessel file's limits, "ideal" none."""

    def ideal_actuator(self) -> Scenario:
        """This scenario on the thesis's ideal actuator (IDEAL_LIMITS), for comparison."""
        return replace(self, vessel=replace(self.vessel, limits=IDEAL_LIMITS), actuator="ideal")

    def trims(self) -> dict[str, Trim]:
        """The trim library of this scenario's vessel and nominal speeds."""
        return trim_library(self.vessel, self.U, self.R)

    def plan(
        self, start_letter: str, items: list[PlanItem], start: np.ndarray | None = None
    ) -> Plan:
        """Build plan items into a plan from this scenario's start (or ``start``)."""
        return build_plan(
            items,
            self.start if start is None else start,
            self.trims(),
            trim_duration=self.trim_duration,
            goal=self.goal,
            start_letter=start_letter,
        )


def _number(data: dict, key: str, where: str, default: float | None = None) -> float:
    if key not in data:
        if default is None:
            raise ScenarioError(f"{where}: missing key '{key}'")
        return default
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ScenarioError(f"{where}: '{key}' must be a number, got {value!r}")
    return float(value)


def _point(data: dict, key: str, where: str, size: int) -> np.ndarray:
    if key not in data:
        raise ScenarioError(f"{where}: missing key '{key}'")
    try:
        value = np.asarray(data[key], dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError(f"{where}: '{key}' must be {size} numbers") from None
    if value.shape != (size,) or not np.all(np.isfinite(value)):
        raise ScenarioError(f"{where}: '{key}' must be {size} numbers, got {data[key]!r}")
    return value


def _polygon(entry: object, k: int, where: str) -> Polygon:
    label = f"{where}: obstacle {k}"
    if isinstance(entry, dict):
        check_keys(entry, OBSTACLE_KEYS, where, ScenarioError, f"obstacles[{k}]")
    if not isinstance(entry, dict) or "polygon" not in entry:
        raise ScenarioError(f"{label}: needs a 'polygon' list of [x, y] vertices")
    try:
        vertices = np.asarray(entry["polygon"], dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError(f"{label}: 'polygon' must be a list of [x, y] pairs") from None
    if vertices.ndim != 2 or vertices.shape[1] != 2 or len(vertices) < 3:
        raise ScenarioError(f"{label}: a polygon needs at least 3 [x, y] vertices")
    poly = Polygon(vertices)
    if not poly.is_valid or poly.area <= 0.0:
        raise ScenarioError(f"{label}: polygon is not simple (it crosses itself or has no area)")
    return poly


def scenario_from_dict(data: dict, where: str, base: Path) -> Scenario:
    """Validate parsed scenario data; vessel paths are resolved relative to ``base``."""
    check_keys(data, KEYS, where, ScenarioError)
    vessel_ref = data.get("vessel", "icebreaker")
    if not isinstance(vessel_ref, str):
        raise ScenarioError(f"{where}: 'vessel' must be a name or a path")
    candidate = base / vessel_ref
    try:
        vessel = load_vessel(candidate if candidate.suffix == ".toml" else vessel_ref)
    except ModelError as exc:
        raise ScenarioError(f"{where}: {exc}") from None
    noise_scale = _number(data, "noise_scale", where, 1.0)
    if noise_scale < 0:
        raise ScenarioError(f"{where}: 'noise_scale' must be >= 0, got {noise_scale:g}")
    vessel = vessel.with_noise_scale(noise_scale)
    if "mean_force" in data:
        beta = vessel.beta.copy()
        beta[[PARAM_INDEX["fU"], PARAM_INDEX["fV"]]] = _point(data, "mean_force", where, 2)
        vessel = vessel.with_beta(beta)
    actuator = data.get("actuator", "limited")
    if actuator not in ACTUATORS:
        raise ScenarioError(f"{where}: 'actuator' must be \"limited\" or \"ideal\"")
    start = _point(data, "start", where, 3)
    start[2] = math.radians(start[2])
    goal = _point(data, "goal", where, 2)
    U = _number(data, "nominal_speed", where, 0.15)
    R = math.radians(_number(data, "nominal_yaw_rate_deg", where, 9.0))
    trim_duration = _number(data, "trim_duration", where, 5.0)
    tolerance = _number(data, "goal_tolerance", where, 0.5)
    for key, value in (("nominal_speed", U), ("nominal_yaw_rate_deg", R),
                       ("trim_duration", trim_duration), ("goal_tolerance", tolerance)):
        if value <= 0:
            raise ScenarioError(f"{where}: '{key}' must be positive")
    raw = data.get("obstacles", [])
    if not isinstance(raw, list):
        raise ScenarioError(f"{where}: 'obstacles' must be an array of tables [[obstacles]]")
    obstacles = tuple(_polygon(entry, k, where) for k, entry in enumerate(raw))
    scenario = Scenario(
        name=str(data.get("name", Path(where).stem)),
        vessel=vessel,
        start=start,
        goal=(float(goal[0]), float(goal[1])),
        goal_tolerance=tolerance,
        U=U,
        R=R,
        trim_duration=trim_duration,
        obstacles=obstacles,
    )
    return scenario.ideal_actuator() if actuator == "ideal" else scenario


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file."""
    path = Path(path)
    data = read_toml(path, "scenario", ScenarioError)
    return scenario_from_dict(data, str(path), path.parent)
