"""The free parameters of a planning problem and their prior covariance (thesis 5.3-5.4).

A declaration only, without the compiled quadrature it feeds (``algorithms.model_uncertainty``),
so that the daemon can state a plan's model uncertainty without loading numba.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from algorithms.model import PARAM_INDEX, PARAM_NAMES


@dataclass(frozen=True)
class ModelUncertainty:
    """The free parameters of a planning problem and their prior covariance.

    The estimate is the planning problem's vessel's parameter values. ``names`` are the
    learner's names (``algorithms.model.PARAM_NAMES``); they and ``covariance`` are stored in
    the order of beta whatever order they are given in. ``order`` is n_H, the Gauss-Hermite
    points per dimension (1: the estimate alone); ``learning_rate_hz`` the learning-data rate
    of the convergence prediction (``algorithms.convergence``).
    """

    names: tuple[str, ...]
    covariance: np.ndarray
    order: int = 2
    learning_rate_hz: float = 1.0

    def __post_init__(self) -> None:
        names = tuple(self.names)
        unknown = [n for n in names if n not in PARAM_INDEX]
        if unknown or not names or len(set(names)) != len(names):
            raise ValueError(f"free parameters must be distinct names of {PARAM_NAMES}, got "
                             f"{names}")
        P = np.array(self.covariance, dtype=float)
        if P.shape != (len(names), len(names)) or not np.all(np.isfinite(P)):
            raise ValueError(f"covariance must be a finite {len(names)}x{len(names)} matrix")
        P = 0.5 * (P + P.T)
        if np.min(np.linalg.eigvalsh(P)) <= 0.0:
            raise ValueError("covariance of the free parameters must be positive definite")
        if not (isinstance(self.order, int | np.integer) and self.order >= 1):
            raise ValueError(f"quadrature order must be an integer >= 1, got {self.order}")
        if not (self.learning_rate_hz > 0 and math.isfinite(self.learning_rate_hz)):
            raise ValueError(f"learning rate must be a positive number of Hz, got "
                             f"{self.learning_rate_hz}")
        order = np.argsort([PARAM_INDEX[n] for n in names])
        P = P[np.ix_(order, order)]
        P.flags.writeable = False
        object.__setattr__(self, "names", tuple(names[i] for i in order))
        object.__setattr__(self, "covariance", P)
        object.__setattr__(self, "order", int(self.order))
        object.__setattr__(self, "learning_rate_hz", float(self.learning_rate_hz))

    @property
    def free(self) -> np.ndarray:
        """(10,) mask of the free parameters in beta."""
        mask = np.zeros(len(PARAM_NAMES), dtype=bool)
        mask[[PARAM_INDEX[n] for n in self.names]] = True
        return mask

    @property
    def prior_covariance(self) -> np.ndarray:
        """The 10x10 prior covariance (zero outside the free block)."""
        P = np.zeros((len(PARAM_NAMES), len(PARAM_NAMES)))
        P[np.ix_(self.free, self.free)] = self.covariance
        return P
