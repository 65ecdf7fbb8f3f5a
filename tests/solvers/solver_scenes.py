"""Scenes shared by the solver tests."""

from __future__ import annotations

import numpy as np

#: The Zhang et al. outdoor anchor box (m), A1 at the origin.
BOX = np.array(
    [[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0], [0, 0, 7.9], [18, 0, 7.9], [18, 12, 7.9], [0, 12, 7.9]],
    dtype=float,
)


def ranges_to(anchors: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Exact distances (..., M) from points (..., 3) to anchors (M, 3)."""
    return np.linalg.norm(points[..., None, :] - anchors, axis=-1)


def random_scene(seed: int, m: int = 8, n: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Random non-degenerate anchors (spread over a 20 m box) and tags inside their hull's box."""
    rng = np.random.default_rng(seed)
    while True:
        anchors = rng.uniform(-10, 10, (m, 3))
        centred = anchors - anchors.mean(0)
        s = np.linalg.svd(centred, compute_uv=False)
        if s[-1] > 0.2 * s[0]:
            break
    lo, hi = anchors.min(0), anchors.max(0)
    pts = rng.uniform(lo + 0.2 * (hi - lo), hi - 0.2 * (hi - lo), (n, 3))
    return anchors, pts
