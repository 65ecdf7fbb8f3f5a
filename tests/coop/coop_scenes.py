"""Scenes shared by the coop tests: an 8-anchor box and a small cluster inside it."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

BOX = np.array(
    [[0, 0, 0], [20, 0, 0], [20, 20, 0], [0, 20, 0], [0, 0, 8], [20, 0, 8], [20, 20, 8], [0, 20, 8]],
    dtype=np.float64,
)


def cluster(rng: np.random.Generator, k: int = 8) -> FloatArray:
    """K positions (K, 3) m spread inside the box."""
    return rng.uniform([3.0, 3.0, 1.5], [17.0, 17.0, 6.5], (k, 3))


def exact_ranges(anchors: FloatArray, p: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Noise-free anchor ranges (K, M) and inter-UAV ranges (K, K, NaN diagonal)."""
    d = np.linalg.norm(p[:, None] - anchors[None], axis=2)
    q = np.linalg.norm(p[:, None] - p[None], axis=2)
    np.fill_diagonal(q, np.nan)
    return d, q
