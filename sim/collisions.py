"""Contact of the true vessel's hull with obstacles, for Monte Carlo collision rates."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.stats import beta

from algorithms.obstacles import Footprint, ObstacleMap


def hull_contact(obstacles: ObstacleMap, footprint: Footprint
                 ) -> Callable[[np.ndarray], np.ndarray]:
    """The ``contact`` hook of ``sim.montecarlo.run_plan``: hull at each pose touches?"""

    def touches(poses: np.ndarray) -> np.ndarray:
        return obstacles.hull_hits(poses, footprint)

    return touches


def clopper_pearson(hits: int, runs: int, level: float = 0.95) -> tuple[float, float]:
    """Exact two-sided binomial confidence interval of a collision rate."""
    alpha = 1.0 - level
    low = 0.0 if hits == 0 else float(beta.ppf(alpha / 2, hits, runs - hits + 1))
    high = 1.0 if hits == runs else float(beta.ppf(1 - alpha / 2, hits + 1, runs - hits))
    return low, high


def verdict(predicted: float, measured: float) -> str:
    """A predicted collision probability against the measured rate, by issue 16's target:
    within 1.25x from 1% to 60% measured, within 1.5x from 0.2% to 1%."""
    if not 0.002 <= measured <= 0.6:
        return "outside the 0.2-60% band"
    band = 1.25 if measured >= 0.01 else 1.5
    ok = 1 / band <= predicted / measured <= band
    return f"within {band}x" if ok else f"OUTSIDE {band}x"
