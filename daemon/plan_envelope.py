"""The predicted error envelope of a plan: its mean path +- the cross-track sigma
(covariance (3.62)-(3.67)). Free of matplotlib, so the Foxglove view can use it too."""

from __future__ import annotations

import numpy as np


def envelope_edges(pose: np.ndarray, ref_heading: np.ndarray,
                   sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left and right edges of ``pose`` (N x 2 or more) +- ``sigma`` (N) across the
    reference heading."""
    nx, ny = -np.sin(ref_heading), np.cos(ref_heading)
    left = np.stack([pose[:, 0] + sigma * nx, pose[:, 1] + sigma * ny], axis=-1)
    right = np.stack([pose[:, 0] - sigma * nx, pose[:, 1] - sigma * ny], axis=-1)
    return left, right


def path_envelope(path: np.ndarray, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left and right edges of ``path`` +- sigma across the path's own direction (for a
    path without its reference headings: a logged or published mean path)."""
    direction = np.gradient(path, axis=0)
    heading = np.arctan2(direction[:, 1], direction[:, 0])
    step = np.hypot(direction[:, 0], direction[:, 1])
    moving = step > 0.3 * max(float(np.median(step)), 1e-12)
    held = np.maximum.accumulate(np.where(moving, np.arange(len(path)), 0))
    return envelope_edges(path, heading[held], sigma)  # turning in place: the last heading
