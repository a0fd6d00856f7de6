"""A plan's predicted learning, path error and collision probability (thesis 5.2.3-5.2.4).

Per channel (X and Y are uncoupled) and per step k, with the reference moving by dr and
the planning value b = b_hat_0 of the gain (5.2.3: the best value known before flying):

    E[tau_k^2]   = (dr/b)^2 (1 + E[P_k]/b^2)            (5.11)-(5.12), with the 1/b^2 the
                                                        printed (5.11)-(5.12) lack
    E[R_{k+1}]   = E[R_k] + E[tau_k^2],  E[R_0] = W/P0  (5.10)
    E[P_{k+1}]   = W / E[R_{k+1}]                        (5.13), zeroth order W E[R]^-1
    V_{k+1}      = E[P_k]/b^2 (V_k + dr^2),  V_0 = 0    (5.15)

and at every time k the wall j at distance d_kj in direction theta_kj is hit with
probability 1/2 erfc(d_kj / sqrt(2 V_kj)), V_kj = cos^2 V_x + sin^2 V_y (5.16)-(5.18);
a plan survives if it clears every wall at every step (5.19), the start and any practice
step included. A wall is one rectangle, one factor of (5.19) per step (not one per cell).

The (1 + E[P_k]/b^2) of (5.12) over-counts the learning when b_hat_0 is the truth (one step:
0.0476 against an exact 0.0909), but it is the thesis's prediction and what reproduces its
14.3% for SENEEEN (without it: 19.1%); it is kept.

The prediction is incremental: a ``Belief`` after k steps is all that step k+1 needs, so
the planner evaluates only the new step of each child.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from algorithms.grid2d.grid_map import Cell, GridMap, GridMapError

MOVES: dict[str, Cell] = {"N": (0, 1), "S": (0, -1), "E": (1, 0), "W": (-1, 0)}
"""The actions of Algorithm 10 and the reference move of each."""


class Belief(NamedTuple):
    """The predicted state after k steps of a plan."""

    steps: int
    """T, the plan duration (5.20)."""
    cell: Cell
    info_x: float
    info_y: float
    """E[R] of each channel (5.10), a priori information W/P0 included."""
    var_x: float
    var_y: float
    """E[P_k] of each gain (5.13)."""
    err_x: float
    err_y: float
    """V_k, the path-error variance of each channel (5.15)."""
    survival: float
    """prod (1 - Phit_kj) so far (5.19)."""

    @property
    def phit(self) -> float:
        """Collision probability of the plan so far (5.19)."""
        return 1.0 - self.survival

    @property
    def cost(self) -> float:
        """g = T / (1 - Phit), the expected time to success (5.20)."""
        return self.steps / self.survival if self.survival > 0.0 else math.inf


class PlanPredictor:
    """The prediction of plans on one map with its a priori gains, P0 and W."""

    def __init__(self, grid: GridMap):
        self.grid = grid
        self.b = grid.gains
        self.W = grid.noise_variance
        c = grid.clearance
        # per free cell: the (d, cos^2, sin^2) of every wall, plain floats for the A* loop
        self._walls: dict[Cell, tuple[tuple[float, float, float], ...]] = {}
        for ix, iy in zip(*np.nonzero(grid.free), strict=True):
            cell = (int(ix) + grid.x_cells[0], int(iy) + grid.y_cells[0])
            self._walls[cell] = tuple(
                zip(c.d[ix, iy].tolist(), c.cos2[ix, iy].tolist(), c.sin2[ix, iy].tolist(),
                    strict=True))

    def start(self) -> Belief:
        """The belief before the first step: the prior, no path error."""
        P0, W = self.grid.prior_variance, self.W
        return Belief(0, self.grid.start, W / P0, W / P0, P0, P0, 0.0, 0.0, 1.0)

    def step(self, belief: Belief, action: str) -> Belief | None:
        """The belief after one more action, or None if its cell is not nominally free."""
        mx, my = MOVES[action]
        cell = (belief.cell[0] + mx, belief.cell[1] + my)
        walls = self._walls.get(cell)
        if walls is None:
            return None
        info_x, var_x, err_x = _channel_step(belief.info_x, belief.var_x, belief.err_x,
                                             mx, self.b[0], self.W)
        info_y, var_y, err_y = _channel_step(belief.info_y, belief.var_y, belief.err_y,
                                             my, self.b[1], self.W)
        survival = belief.survival
        for d, cos2, sin2 in walls:
            v = cos2 * err_x + sin2 * err_y  # (5.16)
            if v > 0.0:
                survival *= 1.0 - 0.5 * math.erfc(d / math.sqrt(2.0 * v))  # (5.18)
        return Belief(belief.steps + 1, cell, info_x, info_y, var_x, var_y, err_x, err_y,
                      survival)


def _channel_step(info: float, var: float, err: float, dr: int, b: float,
                  W: float) -> tuple[float, float, float]:
    """E[R], E[P] and V of one channel after the reference moves by dr (module docstring)."""
    b2 = b * b
    err = var / b2 * (err + dr * dr)          # (5.15), with E[P_k] before this step's data
    info += dr * dr / b2 * (1.0 + var / b2)   # (5.10)-(5.12)
    return info, W / info, err                # (5.13)


@dataclass(frozen=True)
class PlanPrediction:
    """A plan's beliefs at every step, the start included."""

    plan: str
    beliefs: tuple[Belief, ...]

    @property
    def final(self) -> Belief:
        """The belief at the end of the plan."""
        return self.beliefs[-1]

    @property
    def cells(self) -> np.ndarray:
        """(N+1, 2) reference cells."""
        return np.array([b.cell for b in self.beliefs], dtype=float)

    @property
    def gain_variance(self) -> np.ndarray:
        """(N+1, 2) E[P_k] of b_x, b_y."""
        return np.array([(b.var_x, b.var_y) for b in self.beliefs])

    @property
    def error_variance(self) -> np.ndarray:
        """(N+1, 2) V_k of X, Y."""
        return np.array([(b.err_x, b.err_y) for b in self.beliefs])

    @property
    def step_hit(self) -> np.ndarray:
        """(N+1,) the probability of hitting a wall at step k, having cleared the others."""
        survival = np.array([b.survival for b in self.beliefs])
        return 1.0 - survival / np.concatenate([[1.0], survival[:-1]])


def predict_plan(grid: GridMap, plan: str, predictor: PlanPredictor | None = None
                 ) -> PlanPrediction:
    """The prediction of a plan string of N/S/E/W letters; GridMapError if a letter is
    not an action or a step leaves the free cells."""
    predictor = predictor or PlanPredictor(grid)
    beliefs = [predictor.start()]
    for k, action in enumerate(plan.upper()):
        if action not in MOVES:
            raise GridMapError(f"plan {plan!r}: letter {k + 1} ({action!r}) is not N, S, E or W")
        nxt = predictor.step(beliefs[-1], action)
        if nxt is None:
            raise GridMapError(f"plan {plan!r}: step {k + 1} ({action}) enters a wall or "
                               f"leaves the map's grid")
        beliefs.append(nxt)
    return PlanPrediction(plan.upper(), tuple(beliefs))
