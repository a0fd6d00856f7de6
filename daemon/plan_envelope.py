"""The predicted error envelope of a published plan: its mean path +- the cross-track sigma."""

from __future__ import annotations

import numpy as np


def envelope_edges(path: np.ndarray, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left and right edges of ``path`` (N x 2) +- ``sigma`` (N) across the path's direction
    (the predicted cross-track standard deviation, covariance (3.62)-(3.67))."""
    direction = np.gradient(path, axis=0)
    norm = np.linalg.norm(direction, axis=1, keepdims=True)
    normal = np.stack([-direction[:, 1], direction[:, 0]], axis=1) / np.where(norm > 0, norm, 1)
    return path + sigma[:, None] * normal, path - sigma[:, None] * normal
