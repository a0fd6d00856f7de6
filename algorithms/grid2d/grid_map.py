"""A grid map of the 2D example (thesis 5.2) as TOML data, and the robot's clearance to its walls.

The robot is a disk on the cells of a grid, 1 m squares centred on integer points; walls are
axis-aligned rectangles, each one obstacle j of (5.16)-(5.19). A map file::

    name = "wall"
    start = [0, 0]              # integer cell
    goal = [4, 1]
    x_cells = [-2, 6]           # the planner's grid: integer X from -2 to 6, Y from -3 to 1
    y_cells = [-3, 1]
    robot_radius = 0.3          # m (optional, 0.3)
    gains = [1.0, 1.0]          # a priori estimates of b_x, b_y (5.3)
    prior_variance = 1.0        # P0 of each gain (P0 I)
    noise_variance = 0.1        # W of each measured displacement (5.5)

    [[walls]]
    x = [-3.0, 7.0]             # X from .. to (m)
    y = [1.5, 3.5]

Keys are checked: an unknown key is an error naming it (and the nearest valid key), a
missing or bad value is one GridMapError line naming the file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path

import numpy as np

from algorithms.scenario import ScenarioError
from algorithms.toml_file import check_keys, read_toml

Cell = tuple[int, int]

MAP_KEYS = ("name", "start", "goal", "x_cells", "y_cells", "robot_radius", "gains",
            "prior_variance", "noise_variance", "walls")
WALL_KEYS = ("x", "y")


class GridMapError(ScenarioError):
    """A grid map file that cannot be read or does not pose a planning problem."""


@dataclass(frozen=True)
class Clearance:
    """Each cell's distance d_kj from the robot's edge to wall j, and the squared cosine and
    sine of the direction theta_kj of the shortest connecting line (5.16); arrays indexed
    [ix, iy, j] from the grid's lower-left cell."""

    d: np.ndarray
    cos2: np.ndarray
    sin2: np.ndarray


@dataclass(frozen=True)
class GridMap:
    """A planning problem of the 2D example and the learning problem's a priori values."""

    name: str
    start: Cell
    goal: Cell
    x_cells: tuple[int, int]
    y_cells: tuple[int, int]
    robot_radius: float
    walls: np.ndarray = field(repr=False)
    """(n, 4) rectangles [x0, x1, y0, y1]."""
    gains: tuple[float, float]
    prior_variance: float
    noise_variance: float

    @property
    def shape(self) -> tuple[int, int]:
        """Number of cells along X and Y."""
        return (self.x_cells[1] - self.x_cells[0] + 1, self.y_cells[1] - self.y_cells[0] + 1)

    def index(self, cell: Cell) -> tuple[int, int]:
        """Array index of a cell (which must be on the grid)."""
        return cell[0] - self.x_cells[0], cell[1] - self.y_cells[0]

    def on_grid(self, cell: Cell) -> bool:
        """Whether the cell is inside the planner's grid."""
        return (self.x_cells[0] <= cell[0] <= self.x_cells[1]
                and self.y_cells[0] <= cell[1] <= self.y_cells[1])

    @cached_property
    def clearance(self) -> Clearance:
        """Robot-edge distance and direction to every wall from every cell centre."""
        xs = np.arange(self.x_cells[0], self.x_cells[1] + 1, dtype=float)
        ys = np.arange(self.y_cells[0], self.y_cells[1] + 1, dtype=float)
        px, py = np.meshgrid(xs, ys, indexing="ij")
        if len(self.walls) == 0:
            empty = np.zeros((*px.shape, 0))
            return Clearance(empty, empty, empty)
        x0, x1, y0, y1 = (self.walls[:, i] for i in range(4))
        dx = np.clip(px[..., None], x0, x1) - px[..., None]
        dy = np.clip(py[..., None], y0, y1) - py[..., None]
        dist = np.hypot(dx, dy)
        with np.errstate(invalid="ignore", divide="ignore"):
            cos2 = np.where(dist > 0, dx**2 / dist**2, 0.5)
        return Clearance(dist - self.robot_radius, cos2, 1.0 - cos2)

    @cached_property
    def free(self) -> np.ndarray:
        """Cells where the robot's disk, at the cell centre, clears every wall (nominally
        collision-free, Algorithm 10 line 12)."""
        return np.all(self.clearance.d > 0.0, axis=-1)

    def is_free(self, cell: Cell) -> bool:
        """Whether the robot may be planned through this cell."""
        return self.on_grid(cell) and bool(self.free[self.index(cell)])

    def with_learning(self, prior_variance: float | None = None,
                      noise_variance: float | None = None) -> GridMap:
        """This map with another P0 and/or W (None keeps the map's value)."""
        for name, value in (("P0", prior_variance), ("W", noise_variance)):
            if value is not None and not (math.isfinite(value) and value > 0):
                raise GridMapError(f"{name} must be a positive number, got {value!r}")
        return replace(
            self,
            prior_variance=self.prior_variance if prior_variance is None else prior_variance,
            noise_variance=self.noise_variance if noise_variance is None else noise_variance,
        )


def _is_number(value: object, integer: bool) -> bool:
    if isinstance(value, bool):
        return False
    if integer:
        return isinstance(value, int)
    return isinstance(value, int | float) and math.isfinite(value)


def _numbers(data: dict, key: str, where: str, size: int, *, integer: bool = False) -> tuple:
    if key not in data:
        raise GridMapError(f"{where}: missing key '{key}'")
    value = data[key]
    kind = "integers" if integer else "numbers"
    if not (isinstance(value, list) and len(value) == size
            and all(_is_number(v, integer) for v in value)):
        raise GridMapError(f"{where}: '{key}' must be {size} {kind}, got {value!r}")
    return tuple(value) if integer else tuple(float(v) for v in value)


def _positive(data: dict, key: str, where: str, default: float | None = None) -> float:
    if key not in data:
        if default is None:
            raise GridMapError(f"{where}: missing key '{key}'")
        return default
    value = data[key]
    if (isinstance(value, bool) or not isinstance(value, int | float)
            or not math.isfinite(value) or value <= 0):
        raise GridMapError(f"{where}: '{key}' must be a positive number, got {value!r}")
    return float(value)


def _walls(data: dict, where: str) -> np.ndarray:
    raw = data.get("walls", [])
    if not isinstance(raw, list) or not all(isinstance(w, dict) for w in raw):
        raise GridMapError(f"{where}: 'walls' must be an array of tables [[walls]]")
    rows = []
    for k, wall in enumerate(raw):
        label = f"{where}: wall {k}"
        check_keys(wall, WALL_KEYS, label, GridMapError)
        x0, x1 = _numbers(wall, "x", label, 2)
        y0, y1 = _numbers(wall, "y", label, 2)
        if not (x0 < x1 and y0 < y1):
            raise GridMapError(f"{label}: 'x' and 'y' must each be [from, to] with from < to")
        rows.append((x0, x1, y0, y1))
    return np.array(rows, dtype=float).reshape(-1, 4)


def grid_map_from_dict(data: dict, where: str) -> GridMap:
    """Validate parsed map data (``where`` names the file in every error)."""
    check_keys(data, MAP_KEYS, where, GridMapError)
    x_cells = _numbers(data, "x_cells", where, 2, integer=True)
    y_cells = _numbers(data, "y_cells", where, 2, integer=True)
    for key, (lo, hi) in (("x_cells", x_cells), ("y_cells", y_cells)):
        if lo > hi:
            raise GridMapError(f"{where}: '{key}' must be [lowest, highest], got [{lo}, {hi}]")
    gains = _numbers(data, "gains", where, 2)
    if 0.0 in gains:
        raise GridMapError(f"{where}: 'gains' must be nonzero (a zero gain cannot move the robot)")
    name = data.get("name", Path(where).stem)
    if not isinstance(name, str):
        raise GridMapError(f"{where}: 'name' must be a string")
    grid = GridMap(
        name=name,
        start=_numbers(data, "start", where, 2, integer=True),
        goal=_numbers(data, "goal", where, 2, integer=True),
        x_cells=x_cells,
        y_cells=y_cells,
        robot_radius=_positive(data, "robot_radius", where, 0.3),
        walls=_walls(data, where),
        gains=gains,
        prior_variance=_positive(data, "prior_variance", where),
        noise_variance=_positive(data, "noise_variance", where),
    )
    for key in ("start", "goal"):
        cell = getattr(grid, key)
        if not grid.on_grid(cell):
            raise GridMapError(f"{where}: '{key}' {list(cell)} is outside x_cells/y_cells")
        if not grid.is_free(cell):
            raise GridMapError(f"{where}: '{key}' {list(cell)}: the robot there touches a wall")
    return grid


def load_grid_map(path: str | Path) -> GridMap:
    """Read and validate a grid map TOML file."""
    path = Path(path)
    return grid_map_from_dict(read_toml(path, "grid map", GridMapError), str(path))
