"""Where a plan's predicted commands exceed the thruster's limit.

The error statistics of 3.6 (and every collision probability built on them) assume the
control law's force is applied as commanded. The thesis has no actuator limits; the
vessel's thrust is limited (``ActuatorLimits.thrust_max``), and the LQR gains of A.5-A.7
ask for several times trim b's thrust after a start from rest and at every switch that
changes the reference velocity (the mean error jumps, 3.75). The command of (3.40) is
linear in the error, tau = tau_ff - K e0, so the predicted error N(e0_bar, Sigma) gives
it as N(tau_ff - K e0_bar, K Sigma K^T) at every sample; this module reports how much of
a plan's prediction relies on thrust the vessel does not have; what the saturating
thruster makes of that distribution, for the prediction to carry, is
``algorithms.saturated_command`` (compiled, so kept apart: the daemon's processes use this
module without loading numba).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.special import ndtr

if TYPE_CHECKING:
    from algorithms.control import Controller
    from algorithms.error_stats import ErrorPrediction

_NODES, _WEIGHTS = np.polynomial.legendre.leggauss(48)
REACH_SD = 8.0
"""The command's spread is integrated over this many sd either side of its mean."""
def _gains(pred: ErrorPrediction, controllers: Sequence[Controller]) -> np.ndarray:
    """Each sample's maneuver's LQR gain K: (n, 2, 6)."""
    return np.stack([controllers[k].K for k in pred.maneuver])


def mean_commands(pred: ErrorPrediction, controllers: Sequence[Controller]) -> np.ndarray:
    """The force the control law (3.40) commands at the predicted mean error of each
    sample, through that sample's maneuver's controller: (n, 2) [tau_x, tau_y]."""
    K = _gains(pred, controllers)
    tau_ff = np.stack([controllers[k].tau_ff for k in pred.maneuver])
    return tau_ff - np.einsum("nij,nj->ni", K, pred.mean)


def command_covariance(pred: ErrorPrediction, controllers: Sequence[Controller]
                       ) -> np.ndarray:
    """Covariance of the commanded force at each sample, K Sigma K^T: (n, 2, 2)."""
    K = _gains(pred, controllers)
    return K @ pred.cov @ np.transpose(K, (0, 2, 1))


def probability_outside(mean: np.ndarray, cov: np.ndarray, radius: float) -> float:
    """P(|x| > radius) for x ~ N(mean, cov) in the plane: in the covariance's principal
    axes, the integral over the first axis of the normal probability that the second lies
    inside the circle's chord, by Gauss-Legendre in x1 = radius sin(theta) (which takes
    the chord's square root out of the integrand)."""
    if not np.isfinite(radius):
        return 0.0
    lam, vec = np.linalg.eigh(cov)
    m = vec.T @ mean
    sd = np.sqrt(np.maximum(lam, 0.0))
    lo = max(-radius, m[0] - REACH_SD * sd[0])
    hi = min(radius, m[0] + REACH_SD * sd[0])
    if sd[0] < 1e-12 * radius:  # the first axis is deterministic
        x1 = np.array([m[0]])
        w = np.array([1.0]) if abs(m[0]) < radius else np.zeros(1)
    elif lo >= hi:
        return 1.0
    else:
        a, b = math.asin(lo / radius), math.asin(hi / radius)
        theta = 0.5 * (b + a) + 0.5 * (b - a) * _NODES
        x1 = radius * np.sin(theta)
        density = np.exp(-0.5 * ((x1 - m[0]) / sd[0]) ** 2) / (sd[0] * math.sqrt(2 * math.pi))
        w = 0.5 * (b - a) * _WEIGHTS * density * radius * np.cos(theta)
    chord = np.sqrt(np.maximum(radius**2 - x1**2, 0.0))
    if sd[1] < 1e-12 * radius:
        inside = (np.abs(m[1]) < chord).astype(float)
    else:
        inside = ndtr((chord - m[1]) / sd[1]) - ndtr((-chord - m[1]) / sd[1])
    return float(min(max(1.0 - np.sum(w * inside), 0.0), 1.0))


@dataclass(frozen=True)
class Saturation:
    """A plan's predicted command against the thrust limit."""

    thrust_max: float
    expected_fraction: float
    """Expected fraction of the flown time the command exceeds ``thrust_max``."""
    mean_time_over_s: float
    """Time the mean command is above ``thrust_max`` (s)."""
    peak: float
    """Largest |tau| of the mean command."""
    peak_t: float
    """Plan time of the peak (s)."""
    duration: float

    @property
    def exceeded(self) -> bool:
        """True if the command is expected above the limit for 1% of the plan or more."""
        return self.expected_fraction >= 0.01

    def to_json(self) -> dict[str, float | None]:
        """The numbers for a JSON file (``thrust_max`` null for an ideal actuator)."""
        return {"thrust_max": self.thrust_max if np.isfinite(self.thrust_max) else None,
                "expected_fraction": self.expected_fraction,
                "mean_time_over_s": self.mean_time_over_s, "peak": self.peak,
                "peak_t": self.peak_t}

    def describe(self) -> str:
        """One finished sentence for an operator: whether the plan's predicted commands fit
        the thrust limit, how long and how far they exceed it, and what that means."""
        if not np.isfinite(self.thrust_max):
            return (f"Ideal actuator: no thrust limit (the mean command peaks at "
                    f"{self.peak:.2f} model units of tau).")
        unit = "model unit" if self.thrust_max == 1 else "model units"
        limit = f"the thrust limit of {self.thrust_max:g} {unit} of tau"
        if not self.exceeded:
            return (f"The predicted commands stay within {limit} (above it "
                    f"{self.expected_fraction:.1%} of the time).")
        return (f"The predicted commands exceed {limit} {self.expected_fraction:.0%} of the "
                f"time (the mean command for {self.mean_time_over_s:.1f} s of "
                f"{self.duration:.1f} s, peaking at {self.peak / self.thrust_max:.1f} times "
                f"the limit at {self.peak_t:.1f} s), so the error envelope and Phit, which "
                "assume every command is applied in full, are likely optimistic.")


def predicted_saturation(pred: ErrorPrediction, controllers: Sequence[Controller],
                         thrust_max: float, *, paced: bool = True) -> Saturation:
    """The command distribution of ``pred`` against ``thrust_max``, integrated by the
    trapezoidal rule between samples over the time flown: where the limit is applied
    (``paced``) the executor's clock runs at the mean pace (``saturated_command``), so a
    sample stands for 1 / pace as much time as the plan gives it, as the commands are
    counted on the vessel; ``paced=False`` counts the commands of an ideal actuator."""
    tau = mean_commands(pred, controllers)
    magnitude = np.hypot(*tau.T)
    duration = float(pred.t[-1] - pred.t[0])
    cov = command_covariance(pred, controllers)
    outside = np.array([probability_outside(m, S, thrust_max)
                        for m, S in zip(tau, cov, strict=True)])
    from algorithms.saturated_command import saturated_command  # compiled: numba on demand

    flown = np.ones(len(tau))
    for i in np.flatnonzero(outside > 1e-4) if paced else ():
        flown[i] = 1.0 / max(saturated_command(tau[i], cov[i], thrust_max).pace, 1e-3)
    over = (magnitude > thrust_max).astype(float)
    i = int(np.argmax(magnitude))
    return Saturation(float(thrust_max),
                      float(np.trapezoid(outside * flown, pred.t)
                            / max(np.trapezoid(flown, pred.t), 1e-12)),
                      float(np.trapezoid(over, pred.t)), float(magnitude[i]),
                      float(pred.t[i]), duration)
