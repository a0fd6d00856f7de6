"""Model uncertainty in a plan's collision risk by Gauss-Hermite quadrature (thesis 5.3-5.4).

The free parameters beta_f ~ N(beta_hat, P) are integrated out of Phit by the tensor-product
Gauss-Hermite rule (5.27)-(5.30): probabilists' nodes and weights normalised to N(0, 1)
(``numpy.polynomial.hermite_e.hermegauss``, weights / sqrt(2 pi); the thesis's (5.27)
writes the physicists' kernel e^{-x^2}, but (5.30) computes these), n_H per dimension,
N_H = n_H^m points. Each point x_j maps to a parameter vector by (5.31),
beta_j = beta_hat + S x_j with S the symmetric square root of the *current* predicted
covariance, so a point stays the same point from one maneuver to the next as P shrinks
(5.38)-(5.40); the thesis's V_P sqrt(D_P) from a sorting eigen-solver would re-pair them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.polynomial.hermite_e import hermegauss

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


def hermite_rule(order: int, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """Tensor-product Gauss-Hermite nodes x (order^dim, dim) and weights w (order^dim,) for
    E[g(x)], x ~ N(0, I_dim) (5.29)-(5.30): exact for polynomials of degree 2 order - 1 in
    each coordinate. The first coordinate varies slowest ((5.38)'s column order)."""
    nodes, weights = hermegauss(order)
    weights = weights / math.sqrt(2.0 * math.pi)
    grid = np.meshgrid(*([nodes] * dim), indexing="ij")
    wgrid = np.meshgrid(*([weights] * dim), indexing="ij")
    x = np.stack([g.ravel() for g in grid], axis=1)
    w = np.prod(np.stack([g.ravel() for g in wgrid], axis=1), axis=1)
    return x, w


def covariance_root(P: np.ndarray) -> np.ndarray:
    """The symmetric square root S = S^T, S S = P (of a positive semi-definite P): continuous
    in P, so a quadrature point mapped by it moves continuously as P changes."""
    w, V = np.linalg.eigh(0.5 * (P + P.T))
    return (V * np.sqrt(np.maximum(w, 0.0))) @ V.T


def parameter_points(mean: np.ndarray, P: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(5.31): the parameter vectors beta_j = mean + S x_j (N, m) of the nodes x (N, m)."""
    return np.asarray(mean, dtype=float) + x @ covariance_root(P).T
