"""Shape of an anchor constellation: its principal frame, rank, and whether it is (co)planar.

A range-only fix in 3-D needs anchors that span 3-D: with coplanar anchors every fix has a mirror image
across the anchor plane that fits the ranges equally well (the ambiguity is resolved only by a prior, e.g.
"the UAV flies above its ground anchors"); with collinear anchors the fix is free to rotate about the line.
The rank is read from the singular values of the centred anchor coordinates: a direction whose spread is
below ``COPLANAR_TOL`` times the largest spread counts as absent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import GeometryError

__all__ = ["COPLANAR_TOL", "LINE_OFF_M", "AnchorFrame", "anchor_frame", "is_coplanar", "near_line"]

#: Relative spread (smallest / largest singular value of the centred anchors) below which a direction is
#: treated as missing. 1e-6 is far above rounding (1e-16) and far below any surveyed thickness.
COPLANAR_TOL = 1e-6
#: Anchors all within this distance (m) of their best-fit line lie near one line (:func:`near_line`): a
#: tag's place turning about it changes its ranges by at most about twice their distance from it, and an
#: uncalibrated radio's range is good to about 0.55 m at 95 % (noise 0.1 m, biases 0.1 m per link and
#: 0.25 m per tag), so anchors under 0.3 m off leave the circle's places within that of each other
#: (``benchmarks/bench_honesty.py``'s "line 4": 0.1-0.23 m off a 12 m line, no fix determined; a corridor
#: of anchors 1-1.6 m off its axis places 83 % of its fixes).
LINE_OFF_M = 0.3


@dataclass(frozen=True, slots=True)
class AnchorFrame:
    """Principal frame of (subsets of) an anchor constellation.

    Attributes
    ----------
    centroid : (..., D) float64, m
    axes : (..., D, D) float64
        Rows are unit principal directions, largest spread first; the last row is the normal of the
        best-fit plane (oriented so that its last non-zero component, z in 3-D, is >= 0).
    singular_values : (..., D) float64, m
        Spread along each axis (descending).
    rank : (...,) int64
        Number of directions whose spread exceeds ``tol`` times the largest.
    """

    centroid: FloatArray
    axes: FloatArray
    singular_values: FloatArray
    rank: npt.NDArray[np.int64]


def anchor_frame(
    anchors: npt.ArrayLike, mask: npt.ArrayLike | None = None, tol: float = COPLANAR_TOL
) -> AnchorFrame:
    """Principal frame of the anchors selected by each row of ``mask``.

    Parameters
    ----------
    anchors : (M, D) float, m
    mask : (..., M) bool, optional
        Which anchors take part (default all).
    tol : float
        Relative spread below which a direction does not count.

    Returns
    -------
    AnchorFrame
        Leading shape that of ``mask`` without its last axis (scalar fields when mask is None).
    """
    a = np.asarray(anchors, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] == 0:
        raise GeometryError(f"anchors have shape {a.shape}; expected (M, D) with M >= 1")
    m, d = a.shape
    sel = np.ones(m, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    if sel.shape[-1] != m:
        raise GeometryError(f"mask has shape {sel.shape}; expected (..., {m})")
    w = sel.astype(np.float64)
    n = w.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        centroid = (w @ a) / n[..., None]
    centred = (a - centroid[..., None, :]) * w[..., None]
    centred = np.nan_to_num(centred)
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    if vt.shape[-2] < d:  # fewer anchors than dimensions: pad with a completed orthonormal basis
        full = np.linalg.svd(centred, full_matrices=True)
        vt = full[2]
        s = np.concatenate([s, np.zeros((*s.shape[:-1], d - s.shape[-1]))], axis=-1)
    sign = np.where(vt[..., -1, -1:] < 0.0, -1.0, 1.0)
    vt = vt.copy()
    vt[..., -1, :] *= sign
    # Keep the frame right-handed so that positions map back with a rotation.
    det = np.linalg.det(vt)
    vt[..., 0, :] *= np.where(det < 0.0, -1.0, 1.0)[..., None]
    top = s[..., :1]
    rank = (s > tol * np.where(top > 0.0, top, np.inf)).sum(axis=-1).astype(np.int64)
    return AnchorFrame(centroid=centroid, axes=vt, singular_values=s, rank=rank)


def is_coplanar(anchors: npt.ArrayLike, tol: float = COPLANAR_TOL) -> bool:
    """True when (M, 3) anchors span fewer than 3 dimensions (mirror-ambiguous 3-D fixes)."""
    frame = anchor_frame(anchors, tol=tol)
    return bool(frame.rank < 3)


def near_line(anchors: npt.ArrayLike) -> tuple[float, float] | None:
    """(length m, largest distance m from it) of the anchors' best-fit line when they all lie within
    :data:`LINE_OFF_M` of it, else None. Two anchors or fewer always do; in 2-D such a layout leaves the
    mirror across the line, in 3-D the circle about it."""
    a = np.asarray(anchors, dtype=np.float64)
    frame = anchor_frame(a)
    along = (a - frame.centroid) @ frame.axes[0]
    across = float(np.linalg.norm((a - frame.centroid) - along[:, None] * frame.axes[0], axis=1).max())
    if len(a) > 2 and across >= LINE_OFF_M:
        return None
    return float(np.ptp(along)), across
