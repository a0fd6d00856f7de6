"""Flying a plan on the grid robot with learning: the Monte Carlo truth of 5.2.3-5.2.4.

Each run draws true gains b ~ N(b_hat_0, P0) about the a priori estimate (the draw whose
collision rate the prediction, made at b = b_hat_0, describes), starts at the start cell
with the estimate b_hat_0, and at every step k applies the control law (5.3)
tau_k = (r_{k+1} - x_k) / b_hat_k, moves x_{k+1} = x_k + b tau_k (5.1), measures the
displacement y = b tau_k + w, w ~ N(0, W) (5.5), and updates the regularized least-squares
estimate (5.8)-(5.9), written as it is meant (INDEX: b_hat_N = (R0 b_hat_0 + Phi Y^T) /
(R0 + Phi Phi^T), R0 = W / P0). A run collides if the robot's disk touches a wall anywhere
along the straight segment of any step, so thin walls cannot be jumped between steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from scipy.stats import binomtest

from algorithms.grid2d.grid_map import GridMap
from algorithms.grid2d.prediction import MOVES


@dataclass(frozen=True)
class FlightResult:
    """Runs of one plan: paths, learning data, estimates and which runs hit a wall."""

    positions: np.ndarray
    """(runs, N+1, 2) robot positions x_k."""
    tau: np.ndarray
    """(runs, N, 2) control inputs tau_k, the regressors Phi of (5.6)."""
    y: np.ndarray
    """(runs, N, 2) measured displacements y_{k+1}, the outputs Y of (5.6)."""
    estimates: np.ndarray
    """(runs, N+1, 2) b_hat_k, b_hat_0 first."""
    true_gains: np.ndarray
    """(runs, 2) the gains each run flew with."""
    hit: np.ndarray
    """(runs,) whether the run touched a wall."""

    @property
    def runs(self) -> int:
        """Number of runs."""
        return len(self.hit)

    @property
    def collisions(self) -> int:
        """Number of runs that touched a wall."""
        return int(self.hit.sum())

    @property
    def rate(self) -> float:
        """Measured collision probability."""
        return self.collisions / self.runs

    def interval(self, confidence: float = 0.95) -> tuple[float, float]:
        """Wilson interval of the collision probability."""
        ci = binomtest(self.collisions, self.runs).proportion_ci(confidence, method="wilson")
        return float(ci.low), float(ci.high)


def regularized_estimate(b0: np.ndarray, info0: float, phi_y: np.ndarray,
                         phi_phi: np.ndarray) -> np.ndarray:
    """b_hat_N = (R0 b_hat_0 + Phi Y^T) / (R0 + Phi Phi^T) (5.8)-(5.9)."""
    return (info0 * b0 + phi_y) / (info0 + phi_phi)


def fly(grid: GridMap, plan: str, runs: int, rng: np.random.Generator) -> FlightResult:
    """Fly ``plan`` (a valid N/S/E/W string) ``runs`` times with learning (module docstring)."""
    moves = np.array([MOVES[a] for a in plan.upper()], dtype=float).reshape(-1, 2)
    reference = np.asarray(grid.start, dtype=float) + np.vstack(
        [np.zeros((1, 2)), np.cumsum(moves, axis=0)])
    n = len(moves)
    P0, W = grid.prior_variance, grid.noise_variance
    b0 = np.asarray(grid.gains, dtype=float)
    b = b0 + np.sqrt(P0) * rng.standard_normal((runs, 2))
    info0 = W / P0
    positions = np.empty((runs, n + 1, 2))
    estimates = np.empty((runs, n + 1, 2))
    tau = np.empty((runs, n, 2))
    y = np.empty((runs, n, 2))
    positions[:, 0] = reference[0]
    estimates[:, 0] = b0
    phi_y = np.zeros((runs, 2))
    phi_phi = np.zeros((runs, 2))
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        for k in range(n):
            tau[:, k] = (reference[k + 1] - positions[:, k]) / estimates[:, k]       # (5.3)
            positions[:, k + 1] = positions[:, k] + b * tau[:, k]                   # (5.1)
            y[:, k] = b * tau[:, k] + np.sqrt(W) * rng.standard_normal((runs, 2))   # (5.5)
            phi_y += tau[:, k] * y[:, k]
            phi_phi += tau[:, k] ** 2
            estimates[:, k + 1] = regularized_estimate(b0, info0, phi_y, phi_phi)  # (5.9)
    return FlightResult(positions, tau, y, estimates, b, _touches_wall(grid, positions))


def _touches_wall(grid: GridMap, positions: np.ndarray) -> np.ndarray:
    """Whether the disk swept along each run's steps comes within its radius of a wall; a
    run whose position is no longer finite (an estimate through zero) counts as a hit."""
    lost = ~np.all(np.isfinite(positions), axis=(1, 2))
    if len(grid.walls) == 0:
        return lost
    runs, points, _ = positions.shape
    if points == 1:
        positions = np.repeat(positions, 2, axis=1)
    safe = np.where(np.isfinite(positions), positions, 0.0)
    segments = shapely.linestrings(np.stack([safe[:, :-1], safe[:, 1:]], axis=2).reshape(-1, 2, 2))
    x0, x1, y0, y1 = grid.walls.T
    boxes = shapely.box(x0, y0, x1, y1)
    distance = shapely.distance(segments[:, None], boxes[None, :]).reshape(runs, -1)
    return lost | np.any(distance < grid.robot_radius, axis=1)
