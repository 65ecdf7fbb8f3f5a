"""The scene of the honest-quality tests (offline and live): 8 anchors in a 12 x 9 m room, a tag on a loop."""

from __future__ import annotations

import numpy as np

#: Anchors at mixed heights, so that every fix is 3-D determined.
BOX = np.array(
    [
        [0, 0, 0.2],
        [12, 0, 3.5],
        [12, 9, 0.3],
        [0, 9, 3.2],
        [6, -1, 1.0],
        [13, 4.5, 2.0],
        [6, 10, 0.5],
        [-1, 4.5, 3.0],
    ],
    dtype=float,
)


def loop(t: np.ndarray) -> np.ndarray:
    """(..., 3) position of the tag at times ``t`` (s): a 2 m/s loop, gently climbing and sinking."""
    x, y, z = 6 + 4 * np.cos(0.5 * t), 4.5 + 3 * np.sin(0.5 * t), 1.5 + 0.5 * np.sin(0.25 * t)
    return np.stack([x, y, z], axis=-1)
