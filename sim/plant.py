"""The true plant: the nonlinear 3-DOF vessel of thesis 3.2, vectorised over many runs.

    nu_dot  = a nu + b tau + f(psi) + n(nu) + w_nu       (3.4), w_nu ~ N(0, W_nu) white
    eta_dot = J(psi) nu                                    (3.9)

n(nu) holds the terms of (3.3)-(3.5) that vanish on linearisation at rest: quadratic drag
-[du2 |u| u, dv2 |v| v + dvr |v| r, drv |r| v + dr2 |r| r] and, when enabled, the Coriolis
terms [(m22/m11) v r, -(m11/m22) u r, ((m11 - m22)/m33) u v]. The thrust reaches the hull
through the azimuthing thruster: saturated magnitude, servo slewing at its maximum rate.
Integrated by Heun's method with the noise added once per step (strong order 1 for
additive noise).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from algorithms.allocation import allocate, applied_force, slew_azimuth
from algorithms.model import VesselModel, f_body

QUADRATIC_DRAG = ("du2", "dv2", "dvr", "drv", "dr2")


def with_drag(model: VesselModel, scale: float) -> VesselModel:
    """The vessel with its plant's quadratic drag coefficients scaled by ``scale``: the
    model error the predictions tolerate, for the benchmarks' sensitivity runs."""
    p = model.plant
    return replace(model, plant=replace(p, **{k: scale * getattr(p, k) for k in QUADRATIC_DRAG}))


def nonlinear_terms(model: VesselModel, nu: np.ndarray) -> np.ndarray:
    """n(nu): quadratic drag and (optional) Coriolis accelerations, shape (n, 3)."""
    p = model.plant
    u, v, r = nu[:, 0], nu[:, 1], nu[:, 2]
    out = np.stack(
        [
            -p.du2 * np.abs(u) * u,
            -p.dv2 * np.abs(v) * v - p.dvr * np.abs(v) * r,
            -p.drv * np.abs(r) * v - p.dr2 * np.abs(r) * r,
        ],
        axis=-1,
    )
    if p.coriolis:
        out += np.stack(
            [(p.m22 / p.m11) * v * r, -(p.m11 / p.m22) * u * r, ((p.m11 - p.m22) / p.m33) * u * v],
            axis=-1,
        )
    return out


def linear_rates(beta: np.ndarray, nu: np.ndarray, force: np.ndarray, psi: np.ndarray
                 ) -> np.ndarray:
    """a nu + b tau + f(psi) of (4.2) with each run's own parameter vector (beta (n, 10))."""
    a11, b1, a22, a23, b2, a32, a33, b3, fU, fV = beta.T
    u, v, r = nu.T
    c, s = np.cos(psi), np.sin(psi)
    return np.stack([a11 * u + b1 * force[:, 0] + fU * c + fV * s,
                     a22 * v + a23 * r + b2 * force[:, 1] - fU * s + fV * c,
                     a32 * v + a33 * r + b3 * force[:, 1]], axis=-1)


def derivatives(
    model: VesselModel, nu: np.ndarray, eta: np.ndarray, force: np.ndarray,
    beta: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(nu_dot, eta_dot) of the noise-free plant for a batch of states and applied forces;
    ``beta`` (n, 10) gives each run its own linear model instead of the model's."""
    if beta is None:
        nu_dot = nu @ model.a.T + force @ model.b.T + f_body(model.beta, eta[:, 2])
    else:
        nu_dot = linear_rates(beta, nu, force, eta[:, 2])
    nu_dot += nonlinear_terms(model, nu)
    c, s = np.cos(eta[:, 2]), np.sin(eta[:, 2])
    u, v = nu[:, 0], nu[:, 1]
    eta_dot = np.stack([c * u - s * v, s * u + c * v, nu[:, 2]], axis=-1)
    return nu_dot, eta_dot


@dataclass
class PlantState:
    """Batch state of the plant: velocities, poses and the thruster's actual azimuth."""

    nu: np.ndarray
    eta: np.ndarray
    azimuth: np.ndarray

    @classmethod
    def at(cls, runs: int, pose: np.ndarray, nu: np.ndarray | None = None) -> PlantState:
        """``runs`` copies of one initial pose and velocity, thruster pointing aft-to-fore."""
        nu0 = np.zeros(3) if nu is None else np.asarray(nu, dtype=float)
        return cls(
            nu=np.tile(nu0, (runs, 1)),
            eta=np.tile(np.asarray(pose, dtype=float), (runs, 1)),
            azimuth=np.zeros(runs),
        )


class Plant:
    """The true vessel: applies commanded forces through the thruster and integrates."""

    def __init__(self, model: VesselModel, rng: np.random.Generator, *, dt: float = 0.02,
                 betas: np.ndarray | None = None) -> None:
        """``betas`` (runs, 10): each run's true parameter vector (default: the model's)."""
        self.model = model
        self.betas = None if betas is None else np.asarray(betas, dtype=float)
        self.rng = rng
        self.dt = dt
        self._noise_chol = np.linalg.cholesky(model.W_nu + 1e-300 * np.eye(3))

    def thruster(self, state: PlantState, tau_cmd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Applied force after saturation and slew over one step; also the slew-limited mask."""
        lim = self.model.limits
        thrust, target = allocate(tau_cmd, state.azimuth, lim)
        new_az = slew_azimuth(state.azimuth, target, self.dt, lim.azimuth_rate_rad_s)
        limited = np.abs(new_az - target) > 1e-12
        state.azimuth = new_az
        return applied_force(thrust, new_az), limited

    def step(self, state: PlantState, force: np.ndarray) -> None:
        """Advance every run by dt under the applied force, in place."""
        dt = self.dt
        noise = self.rng.standard_normal(state.nu.shape) @ self._noise_chol.T * np.sqrt(dt)
        k1n, k1e = derivatives(self.model, state.nu, state.eta, force, self.betas)
        nu_p = state.nu + dt * k1n + noise
        eta_p = state.eta + dt * k1e
        k2n, k2e = derivatives(self.model, nu_p, eta_p, force, self.betas)
        state.nu = state.nu + 0.5 * dt * (k1n + k2n) + noise
        state.eta = state.eta + 0.5 * dt * (k1e + k2e)
