"""What a saturating thruster applies for a Gaussian command: the statistical linearisation
of the thrust limit that the prediction carries where the command reaches it (not in the
thesis; the command's distribution is ``algorithms.saturation``'s)."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

_HERMITE_X, _HERMITE_W = np.polynomial.hermite_e.hermegauss(32)
_Z = np.stack(np.meshgrid(_HERMITE_X, _HERMITE_X, indexing="ij"), axis=-1).reshape(-1, 2)
_ZW = np.outer(_HERMITE_W, _HERMITE_W).ravel() / (2.0 * np.pi)
"""32 x 32 Gauss-Hermite rule for E[g(z)], z ~ N(0, I_2)."""


class SaturatedCommand(NamedTuple):
    """What a saturating thruster applies for a Gaussian command tau ~ N(mean, cov)."""

    mean: np.ndarray
    """E[sat(tau)] (2,): the mean applied force."""
    gain: np.ndarray
    """E[d sat / d tau] (2, 2): the effective gain (statistical linearisation), so that
    sat(tau) ~ mean + gain (tau - E[tau]) for the spread."""
    pace: float
    """E[min(1, limit / |tau|)]: the executor's mean clock rate (``execution``)."""
    pace_gain: np.ndarray
    """E[d pace / d tau] (2,), likewise."""


def saturated_command(mean: np.ndarray, cov: np.ndarray, limit: float) -> SaturatedCommand:
    """Statistical linearisation of the thrust magnitude limit sat(tau) = tau min(1, L/|tau|)
    for tau ~ N(mean, cov) (Gelb's describing function for a random input).

    Expectations by a 32 x 32 Gauss-Hermite rule in the covariance's principal axes,
    compiled (a few microseconds: the prediction calls it at every saturated step). The
    gain is Stein's lemma, E[sat' (tau)] V_i sd_i = E[sat(tau) z_i] along each axis i with
    spread (the integrand is then continuous, where sat' jumps at the limit), and the
    derivative itself along an axis without spread (a deterministic command).
    """
    mean = np.asarray(mean, dtype=float)
    if not np.isfinite(limit):
        return SaturatedCommand(mean.copy(), np.eye(2), 1.0, np.zeros(2))
    lam, V = _eigh2(np.asarray(cov, dtype=float))
    out = _moments(mean, np.sqrt(np.maximum(lam, 0.0)), V, float(limit), _Z, _ZW)
    return SaturatedCommand(out[:2], out[2:6].reshape(2, 2) @ V.T, float(out[6]),
                            out[7:] @ V.T)


@njit(cache=True)
def _moments(mean: np.ndarray, sd: np.ndarray, V: np.ndarray, limit: float, z: np.ndarray,
             w: np.ndarray) -> np.ndarray:
    """[E sat(tau) (2), E[sat'(tau)] V row by row (4), E p(tau), E[p'(tau)] V (2)] with
    p = min(1, L/|tau|), for tau = mean + V diag(sd) z over the rule's nodes z, weights w."""
    out = np.zeros(9)
    spread = (sd[0] > 1e-9 * limit, sd[1] > 1e-9 * limit)
    for n in range(len(w)):
        t0 = mean[0] + V[0, 0] * sd[0] * z[n, 0] + V[0, 1] * sd[1] * z[n, 1]
        t1 = mean[1] + V[1, 0] * sd[0] * z[n, 0] + V[1, 1] * sd[1] * z[n, 1]
        size = max(math.hypot(t0, t1), 1e-300)
        scale = min(1.0, limit / size)
        a0, a1 = scale * t0, scale * t1
        out[0] += w[n] * a0
        out[1] += w[n] * a1
        out[6] += w[n] * scale
        for i in range(2):
            if spread[i]:  # Stein's lemma
                out[2 + i] += w[n] * a0 * z[n, i] / sd[i]
                out[4 + i] += w[n] * a1 * z[n, i] / sd[i]
                out[7 + i] += w[n] * scale * z[n, i] / sd[i]
            elif size > limit:  # sat' V_i = scale (V_i - (u . V_i) u), u = tau / |tau|
                u0, u1 = t0 / size, t1 / size
                radial = u0 * V[0, i] + u1 * V[1, i]
                out[2 + i] += w[n] * scale * (V[0, i] - radial * u0)
                out[4 + i] += w[n] * scale * (V[1, i] - radial * u1)
                out[7 + i] -= w[n] * scale * radial / size
            else:
                out[2 + i] += w[n] * V[0, i]
                out[4 + i] += w[n] * V[1, i]
    return out


def _eigh2(S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (ascending) and eigenvectors (columns) of a symmetric 2 x 2 matrix, in
    closed form (numpy's eigh costs more than the rest of ``saturated_command``)."""
    a, b, c = float(S[0, 0]), 0.5 * float(S[0, 1] + S[1, 0]), float(S[1, 1])
    half = math.hypot(0.5 * (a - c), b)
    angle = 0.5 * math.atan2(2.0 * b, a - c)  # the larger eigenvalue's axis
    co, si = math.cos(angle), math.sin(angle)
    mid = 0.5 * (a + c)
    return np.array([mid - half, mid + half]), np.array([[-si, co], [co, si]])
