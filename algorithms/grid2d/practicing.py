"""The condition for practicing (thesis 5.2.8, (5.21)-(5.26)) on the map of Figure 5-6.

The shortest plan p0 (duration T0) first moves along the gain b_y on its last step, with
E[P_y] = P0, and ends d from the wall; the practicing plan p1 = p0 plus one S and one N in
the open (dT = 2) ends with the variance of two learning steps:

    Phit,0 = 1/2 erfc(d |b| / sqrt(2 P0))                                         (5.22)
    V_y    = W / (2 + P0/b^2 + b^2 W/P0 + W / (1 + P0/b^2 + b^2 W/P0))            (5.24)
    Phit,1 = 1/2 erfc(d / sqrt(2 V_y))                                           (5.25)

p1 is chosen when T1 / (1 - Phit,1) < T0 / (1 - Phit,0) (5.21), i.e.

    erf(d / sqrt(2 V_y)) - (1 + dT/T0) erf(d |b| / sqrt(2 P0)) - dT/T0 > 0         (5.26)

V_y is (5.13)-(5.15) evaluated with the 1/b^2 of (5.11)-(5.12) (the printed (5.23)-(5.26)
lack it; at |b| = 1, the map's value, the forms agree). (5.26) counts only the risk of
the last step: it leaves out the practice step's own risk, so it can prefer practicing
where the planner, which counts every step (5.19), does not.
"""

from __future__ import annotations

import numpy as np
from scipy.special import erf, erfc


def phit_without_practice(P0: np.ndarray, b: float, d: float) -> np.ndarray:
    """Phit,0 of the shortest plan (5.22)."""
    return 0.5 * erfc(d * abs(b) / np.sqrt(2.0 * np.asarray(P0)))


def practiced_error_variance(P0: np.ndarray, W: np.ndarray, b: float) -> np.ndarray:
    """V_y at the last step after one practice S and N (5.23)-(5.24)."""
    P0, W = np.asarray(P0), np.asarray(W)
    b2 = b * b
    first = 1.0 + P0 / b2 + b2 * W / P0
    return W / (1.0 + first + W / first)


def phit_with_practice(P0: np.ndarray, W: np.ndarray, b: float, d: float) -> np.ndarray:
    """Phit,1 of the practicing plan, last step only (5.25)."""
    return 0.5 * erfc(d / np.sqrt(2.0 * practiced_error_variance(P0, W, b)))


def practicing_pays(P0: np.ndarray, W: np.ndarray, b: float, d: float, T0: int,
                    dT: int) -> np.ndarray:
    """Where (5.26) holds: the practicing plan has the lower cost T / (1 - Phit)."""
    ratio = dT / T0
    margin = (erf(d / np.sqrt(2.0 * practiced_error_variance(P0, W, b)))
              - (1.0 + ratio) * erf(d * abs(b) / np.sqrt(2.0 * np.asarray(P0))) - ratio)
    return margin > 0.0
