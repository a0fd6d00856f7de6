"""Algorithm 10: the expanding A* of the 2D example (thesis 5.2.5).

A node is a plan from the start; its children append one action N, S, E or W and are kept
if the new cell is nominally collision-free. The cost of a plan is g = T / (1 - Phit) (5.20)
with its predicted collision probability (``prediction``), so the search space is a tree
(the cost at a cell depends on the path there; cells may be revisited, as practicing
does). h is the nominal length of the shortest free path from the plan's end to the goal,
the grid's exact counterpart of the Manhattan-edged visibility graph of 5.2.5. The queue is
ordered by f = (T + h) / (1 - Phit), like the vessel's planner: a lower bound of the final
cost (Phit only grows) at least as tight as Algorithm 10's g + h, so the first plan popped
at the goal is optimal and fewer plans are expanded. A free path from the start is checked
first (h finite), as 5.2.5 asks.

Two plans at one cell where one is no worse in every respect that decides the future
(``_Front``) make the other redundant: it is dropped, which never changes the optimal cost
(``prune=False`` searches the whole tree, for comparison).
"""

from __future__ import annotations

import heapq
import itertools
import math
import time
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import shortest_path

from algorithms.grid2d.grid_map import Cell, GridMap, GridMapError
from algorithms.grid2d.prediction import (
    MOVES,
    Belief,
    PlanPrediction,
    PlanPredictor,
    predict_plan,
)

MAX_ITERATIONS = 500_000
"""Plans removed from the queue before the search gives up (a bound on time and memory)."""


@dataclass(frozen=True)
class SearchResult:
    """The optimal plan, its prediction, and what finding it took."""

    prediction: PlanPrediction
    iterations: int
    """Plans removed from the queue (the while loop of Algorithm 10)."""
    seconds: float


def distance_to_goal(grid: GridMap) -> dict[Cell, float]:
    """Length of the shortest nominally free path from each free cell to the goal."""
    free = np.argwhere(grid.free)
    number = {tuple(ix): n for n, ix in enumerate(free.tolist())}
    rows, cols = [], []
    for n, (ix, iy) in enumerate(free.tolist()):
        for dx, dy in ((1, 0), (0, 1)):
            m = number.get((ix + dx, iy + dy))
            if m is not None:
                rows.append(n)
                cols.append(m)
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(free), len(free)))
    goal = number[grid.index(grid.goal)]
    dist = shortest_path(graph.tocsr(), directed=False, unweighted=True, indices=goal)
    return {(ix + grid.x_cells[0], iy + grid.y_cells[0]): float(dist[n])
            for n, (ix, iy) in enumerate(free.tolist())}


def plan_grid(grid: GridMap, max_iterations: int = MAX_ITERATIONS,
              prune: bool = True) -> SearchResult:
    """The plan of least T / (1 - Phit) from start to goal (Algorithm 10); GridMapError if
    no free path exists or the search exceeds ``max_iterations``."""
    t0 = time.perf_counter()
    h = distance_to_goal(grid)
    if math.isinf(h[grid.start]):
        raise GridMapError(f"map {grid.name}: no nominally free path from the start "
                           f"{list(grid.start)} to the goal {list(grid.goal)}")
    predictor = PlanPredictor(grid)
    threshold = tuple(math.sqrt(grid.noise_variance) / b**2 for b in grid.gains)
    fronts: dict[Cell, _Front] = {}
    order = itertools.count()
    root = predictor.start()
    queue: list = [(h[root.cell], next(order), root, "")]
    iterations = 0
    while queue:
        _, _, belief, plan = heapq.heappop(queue)
        iterations += 1
        if belief.cell == grid.goal:
            return SearchResult(predict_plan(grid, plan, predictor), iterations,
                                time.perf_counter() - t0)
        if iterations >= max_iterations:
            raise GridMapError(
                f"map {grid.name}: search stopped after {iterations} iterations without "
                f"reaching the goal (P0 {grid.prior_variance:g}, W {grid.noise_variance:g})")
        for action in MOVES:
            child = predictor.step(belief, action)
            if child is None or child.survival <= 0.0:
                continue
            if prune:
                front = fronts.get(child.cell)
                if front is None:
                    front = fronts[child.cell] = _Front(threshold)
                if not front.admit(child):
                    continue
            heapq.heappush(queue, ((child.steps + h[child.cell]) / child.survival,
                                   next(order), child, plan + action))
    raise GridMapError(f"map {grid.name}: every plan to the goal is certain to collide")


class _Front:
    """The non-dominated beliefs that reached one cell, as rows [T, survival, V_x, V_y,
    E[R_x], E[R_y]].

    Belief a dominates b when every continuation of b costs at least as much as the same
    continuation of a: a is no longer, no likelier to have collided, and per channel has no
    larger V and no less information E[R], where the information is either equal or past
    sqrt(W)/b^2 in both. Past that point one more step's E[R] (5.10)-(5.12) grows with E[R],
    so by induction a's E[R] stays larger and its E[P], V (5.15) smaller, and every later
    step's survival factor (5.18) is larger: dropping b never loses the optimal plan.
    """

    def __init__(self, threshold: tuple[float, float]):
        self.threshold = np.array(threshold)
        self.rows = np.empty((16, 6))
        self.count = 0

    def admit(self, b: Belief) -> bool:
        """Whether ``b`` is not dominated; if so it joins the front, displacing the beliefs
        it dominates."""
        if self.count == len(self.rows):
            self.rows = np.concatenate([self.rows, np.empty_like(self.rows)])
        new = np.array([b.steps, b.survival, b.err_x, b.err_y, b.info_x, b.info_y])
        count = _admit(self.rows, self.count, new, self.threshold)
        if count < 0:
            return False
        self.count = count
        return True


@njit(cache=True)
def _dominates(a: np.ndarray, b: np.ndarray, threshold: np.ndarray) -> bool:
    """Whether row a dominates row b (``_Front``)."""
    if a[0] > b[0] or a[1] < b[1] or a[2] > b[2] or a[3] > b[3]:
        return False
    for col in range(2):
        ra, rb = a[4 + col], b[4 + col]
        if ra != rb and not (ra >= rb >= threshold[col]):
            return False
    return True


@njit(cache=True)
def _admit(rows: np.ndarray, count: int, new: np.ndarray, threshold: np.ndarray) -> int:
    """-1 if a row dominates ``new``; else the new count after dropping the rows ``new``
    dominates and appending it (``rows`` has room for one more)."""
    for i in range(count):
        if _dominates(rows[i], new, threshold):
            return -1
    kept = 0
    for i in range(count):
        if not _dominates(new, rows[i], threshold):
            rows[kept] = rows[i]
            kept += 1
    rows[kept] = new
    return kept + 1
