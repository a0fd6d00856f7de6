"""The thesis's System 2 (3.7.1): a linear system with a scalar output and a constraint.

The test bed of the particle-absorption prediction (Algorithm 6): a fourth-order linear
system driven by white noise whose output y = x3 must stay below a moving constraint d(t).
The Monte Carlo here steps the system by its exact discrete-time transition (Phi = e^{A dt}
and the noise covariance of (3.62) over dt), so the only approximation left in the
measured survival is that y is checked at the sample times.
"""

from __future__ import annotations

import numpy as np

from algorithms.error_stats import covariance_propagator

A2 = np.array([[1.04, 1.20, 0.50, 0.85], [-4.18, -4.01, -1.56, -2.66],
               [1.0, 0.0, 0.0, 0.25], [0.0, 1.0, 0.0, 0.0]])
W2 = np.diag([0.001, 0.001, 0.0, 0.0])
C2 = np.array([0.0, 0.0, 1.0, 0.0])
"""System 2's state matrix, noise intensity and output row."""


def survival(d: np.ndarray, t: np.ndarray, runs: int, seed: int) -> np.ndarray:
    """Fraction of ``runs`` trajectories from x = 0 with y < d at every sample time of t
    (uniform spacing), at each sample time."""
    rng = np.random.default_rng(seed)
    dt = t[1] - t[0]
    Phi, Qd = covariance_propagator(A2, W2, dt)
    vals, vecs = np.linalg.eigh(Qd)
    L = vecs * np.sqrt(np.clip(vals, 0.0, None))
    x = np.zeros((runs, 4))
    alive = np.ones(runs, dtype=bool)
    out = [1.0]
    for k in range(1, len(t)):
        x = x @ Phi.T + rng.standard_normal((runs, 4)) @ L.T
        alive &= x @ C2 < d[k]
        out.append(alive.mean())
    return np.array(out)
