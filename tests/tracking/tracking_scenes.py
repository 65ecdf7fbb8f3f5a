"""Simulated flights shared by the tracking tests."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from uwbswarm.tracking import cv_process_noise, cv_transition

FloatArray = npt.NDArray[np.float64]

BOX = np.array(
    [[0, 0, 0], [20, 0, 0], [20, 20, 0], [0, 20, 0], [0, 0, 8], [20, 0, 8], [20, 20, 8], [0, 20, 8]],
    dtype=np.float64,
)


def cv_truth(rng: np.random.Generator, n: int, dt: float, q: float, x0: FloatArray) -> FloatArray:
    """(N, 6) states drawn from the CV model itself (so the filter's model is exactly right)."""
    f = cv_transition(dt)
    chol = np.linalg.cholesky(cv_process_noise(dt, q))
    out = np.empty((n, 6))
    x = np.asarray(x0, dtype=np.float64)
    for e in range(n):
        out[e] = x
        x = f @ x + chol @ rng.standard_normal(6)
    return out


def ranges_to(anchors: FloatArray, pos: FloatArray, rng: np.random.Generator, sigma: float) -> FloatArray:
    """Noisy ranges (..., M) from positions (..., 3)."""
    d = np.linalg.norm(pos[..., None, :] - anchors, axis=-1)
    return d + rng.normal(0.0, sigma, d.shape)
