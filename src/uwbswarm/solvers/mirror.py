"""The mirror of coplanar anchors, resolved by a stated prior: the side of their plane the tag is on.

With coplanar anchors (a ground robot's four responders, four anchors on a ceiling) every 3-D fix has a mirror
image across the anchors' plane that fits the ranges equally well; the solvers flag such fixes AMBIGUOUS.
Only a prior resolves it, and it must be stated: ``side="above"`` (the tag is on the side the plane's normal
points to, the normal taken with a non-negative z: above ground anchors) or ``"below"``. The plane is that of
the anchors each fix used.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray
from uwbswarm.choice import Choice
from uwbswarm.estimate import Status
from uwbswarm.geometry import anchor_frame

__all__ = ["HORIZONTAL_COS", "Side", "anchor_plane", "default_side", "resolve_side"]

#: A plane whose normal is within 10 degrees of vertical counts as horizontal (see :func:`default_side`).
HORIZONTAL_COS = float(np.cos(np.radians(10.0)))


class Side(Choice):
    """The side of coplanar anchors' plane a tag is on (its normal has a non-negative z)."""

    __label__ = "side"

    ABOVE = "above"
    BELOW = "below"


def anchor_plane(anchors: npt.ArrayLike) -> tuple[FloatArray, FloatArray] | None:
    """(centroid (3,), unit normal (3,) with n_z >= 0) of coplanar anchors, or None if they span 3-D."""
    frame = anchor_frame(anchors)
    if int(frame.rank) >= 3:
        return None
    return np.asarray(frame.centroid, dtype=np.float64), np.asarray(frame.axes[-1], dtype=np.float64)


def default_side(anchors: npt.ArrayLike) -> Side | None:
    """``Side.ABOVE`` when every anchor lies in one horizontal plane, else None (no default).

    That is the ground-robot and floor-anchor case (a UAV or a tag on a mast flies above its responders),
    the one prior that resolves the mirror without data; whoever applies it says so, and a stated side
    overrides it. A tilted or vertical plane (anchors on a wall) gets no default: its fixes stay AMBIGUOUS.
    """
    plane = anchor_plane(anchors)
    if plane is None or abs(float(plane[1][2])) < HORIZONTAL_COS:
        return None
    return Side.ABOVE


def resolve_side(
    anchors: npt.ArrayLike,
    positions: npt.ArrayLike,
    status: npt.ArrayLike,
    used: npt.ArrayLike,
    side: Side | str,
) -> tuple[FloatArray, npt.NDArray[np.int64]]:
    """Move AMBIGUOUS fixes to the stated side of their anchors' plane and mark them OK.

    Parameters
    ----------
    anchors : (M, 3) float, m
    positions : (..., 3) float, m
    status : (...,) int
        :class:`~uwbswarm.estimate.Status` codes.
    used : (..., M) bool
        The anchors each fix used (their plane is the mirror's).
    side : Side or {"above", "below"}

    Returns
    -------
    positions : (..., 3) float64, m
    status : (...,) int64
    """
    s = Side.parse(side)
    a = np.asarray(anchors, dtype=np.float64)
    p = np.array(positions, dtype=np.float64)
    st = np.array(status, dtype=np.int64)
    amb = st == Status.AMBIGUOUS
    if not amb.any():
        return p, st
    frame = anchor_frame(a, mask=np.asarray(used, dtype=bool)[amb])
    normal = frame.axes[..., -1, :]
    off = np.einsum("ni,ni->n", p[amb] - frame.centroid, normal)
    wrong = (off < 0) if s is Side.ABOVE else (off > 0)
    moved = p[amb] - np.where(wrong, 2.0 * off, 0.0)[:, None] * normal  # the mirror image
    p[amb] = moved
    st[amb] = Status.OK
    return p, st
