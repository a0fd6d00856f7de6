"""Thrust allocation for one azimuthing thruster: (tau_x, tau_y) to thrust and azimuth.

The thruster is reversible and the servo sweeps +-180 deg, so every force has two
realisations, (T, delta) and (-T, delta +- pi). The one nearer the current azimuth is taken,
so the servo never swings half a turn for a sign change of tau_x. Thrust magnitude is
saturated at the vessel's limit; the servo's slew rate (A.2.2) is applied by
``slew_azimuth``, in one place of each chain: the plant's thruster (``sim.plant``) and the
boat's output driver (``drivers.actuators``). Vectorised over a leading batch axis.
"""

from __future__ import annotations

import numpy as np

from algorithms.model import ActuatorLimits


def allocate(
    tau: np.ndarray, azimuth_now: np.ndarray, limits: ActuatorLimits
) -> tuple[np.ndarray, np.ndarray]:
    """Signed thrust and target azimuth realising tau (..., 2), nearest the current azimuth."""
    tau = np.asarray(tau, dtype=float)
    thrust = np.minimum(np.hypot(tau[..., 0], tau[..., 1]), limits.thrust_max)
    angle = np.arctan2(tau[..., 1], tau[..., 0])
    flipped = angle - np.pi * np.sign(angle + 1e-300)
    lim = limits.azimuth_max_rad
    ok_a = np.abs(angle) <= lim
    ok_f = np.abs(flipped) <= lim
    use_flip = ok_f & (~ok_a | (np.abs(flipped - azimuth_now) < np.abs(angle - azimuth_now)))
    target = np.where(use_flip, flipped, np.clip(angle, -lim, lim))
    return np.where(use_flip, -thrust, thrust), target


def slew_azimuth(azimuth_now: np.ndarray, target: np.ndarray, dt: float,
                 rate_rad_s: float) -> np.ndarray:
    """The azimuth after moving toward ``target`` for dt at the servo's maximum rate."""
    step = rate_rad_s * dt
    return azimuth_now + np.clip(target - azimuth_now, -step, step)


def applied_force(thrust: np.ndarray, azimuth: np.ndarray) -> np.ndarray:
    """(tau_x, tau_y) produced by a signed thrust along the azimuth angle."""
    return np.stack([thrust * np.cos(azimuth), thrust * np.sin(azimuth)], axis=-1)
