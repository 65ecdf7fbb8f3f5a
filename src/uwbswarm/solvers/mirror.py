"""The mirror of coplanar anchors, resolved by a stated prior: the side of their plane the tag is on.

With coplanar anchors (a ground robot's four responders, four anchors on a ceiling) every 3-D fix has a mirror
image across the anchors' plane that fits the ranges equally well; the solvers flag such fixes AMBIGUOUS.
Only a prior resolves it, and it must be stated: ``side="above"`` (the tag is on the side the plane's normal
points to, the normal taken with a non-negative z: above ground anchors) or ``"below"``. The plane is that of
the anchors each fix used.

Anchors are rarely exactly coplanar: tripods and mounts put floor anchors a few centimetres apart in height,
and then every estimator has a solution on each side whose ranges differ by less than their noise, with
no exact rank deficiency to flag it. :func:`near_mirror` finds those estimates after the fact (the anchors
lie so near their best-fit plane that no place resolves the mirror across it with one range to each, and
the estimate's own information does not either) and applies the same prior to them, or flags them
AMBIGUOUS.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import BoolArray, FloatArray
from uwbswarm.choice import Choice
from uwbswarm.estimate import Status
from uwbswarm.geometry import anchor_frame

__all__ = [
    "HORIZONTAL_COS",
    "MIRROR_RESOLVED_Q",
    "MirrorPlane",
    "NearMirror",
    "Side",
    "TrackMirror",
    "anchor_plane",
    "default_side",
    "mirror_plane",
    "near_mirror",
    "nearly_flat",
    "reflect_across",
    "resolve_side",
    "track_mirror",
]

#: A plane whose normal is within 10 degrees of vertical counts as horizontal (see :func:`default_side`).
HORIZONTAL_COS = float(np.cos(np.radians(10.0)))

#: The ranges resolve a mirror when they would pick the wrong side less than once in 100. With q the sum of
#: the squared whitened differences between the ranges the estimate and its mirror predict, the wrong
#: side's chi-square exceeds the right one's by q + 2 sqrt(q) z (z ~ N(0, 1)), which is negative with
#: chance Phi(-sqrt(q) / 2); 1 % at q = (2 x 2.326)² = 21.6.
MIRROR_RESOLVED_Q = (2.0 * 2.3263478740408408) ** 2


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


@dataclass(frozen=True, slots=True)
class MirrorPlane:
    """The best-fit plane of an anchor layout (in 2-D: line), for :func:`near_mirror`.

    Attributes
    ----------
    centroid, normal : (3,) float64
        A point of it and its unit normal (z >= 0 in 3-D; z = 0 in 2-D, where the normal is horizontal).
    offsets : (M,) float64, m
        Each anchor's signed distance from it.
    """

    centroid: FloatArray
    normal: FloatArray
    offsets: FloatArray


def mirror_plane(anchors: npt.ArrayLike, dims: int = 3) -> MirrorPlane:
    """The best-fit plane of (M, 3) anchors (``dims = 2``: their best-fit line in the horizontal plane)."""
    a = np.asarray(anchors, dtype=np.float64)
    if dims == 2:
        frame = anchor_frame(a[:, :2])
        centroid = np.r_[np.asarray(frame.centroid), 0.0]
        normal = np.r_[np.asarray(frame.axes[-1]), 0.0]
    else:
        frame = anchor_frame(a)
        centroid, normal = np.asarray(frame.centroid), np.asarray(frame.axes[-1])
    return MirrorPlane(centroid, normal, (a - centroid) @ normal)


def nearly_flat(plane: MirrorPlane, spread: float) -> bool:
    """True when no place resolves its mirror across the plane with one range to each anchor: the
    differences, each at most twice an anchor's distance from the plane, sum to less than
    MIRROR_RESOLVED_Q at the range variance ``spread`` (m²). See :func:`near_mirror`."""
    return float(np.sum((2.0 * plane.offsets) ** 2)) / spread < MIRROR_RESOLVED_Q


class TrackMirror(NamedTuple):
    """The plane a tracker keeps its tags to one side of (:func:`track_mirror`)."""

    point: FloatArray
    normal: FloatArray  # unit
    side: Side | None  # the prior, None: none
    exact: bool  # the anchors are coplanar (else only flat for the radios)


def track_mirror(anchors: npt.ArrayLike, sigma: float, side: Side | str | None) -> TrackMirror | None:
    """The mirror a tracker must keep to one side of: the anchors' plane when they are coplanar (exact),
    or their best-fit plane when they are flat for radios of noise ``sigma`` (:func:`nearly_flat`; the side
    then defaults to ABOVE a plane within 10 degrees of horizontal, as :func:`near_mirror` takes it); None
    when the ranges resolve every mirror."""
    a = np.asarray(anchors, dtype=np.float64)
    chosen = Side.parse(side) if side is not None else None
    exact = anchor_plane(a)
    if exact is not None:
        return TrackMirror(exact[0], exact[1], chosen, True)
    near = mirror_plane(a)
    if not nearly_flat(near, sigma**2):
        return None
    return TrackMirror(near.centroid, near.normal, _near_side_prior(near.normal, chosen), False)


def _near_side_prior(normal: FloatArray, side: Side | None) -> Side | None:
    """The side prior for a nearly coplanar layout: the stated one, else ABOVE a plane within 10 degrees of
    horizontal (floor anchors and a flying tag), else none."""
    if side is None and abs(float(normal[2])) >= HORIZONTAL_COS:
        return Side.ABOVE
    return side


def reflect_across(
    centroid: FloatArray,
    normal: FloatArray,
    positions: FloatArray,
    covariance: FloatArray,
    which: BoolArray,
    velocities: FloatArray | None = None,
) -> None:
    """Replace the ``which`` estimates by their mirror images across the plane (centroid, unit normal), in
    place: position ``x - 2 ((x - c) . n) n``, covariance ``R P R`` and velocity ``R v``, R = I - 2 n n^T."""
    if not which.any():
        return
    r = np.eye(3) - 2.0 * np.outer(normal, normal)
    off = (positions[which] - centroid) @ normal
    positions[which] -= 2.0 * off[:, None] * normal
    covariance[which] = r @ covariance[which] @ r
    if velocities is not None:
        velocities[which] = velocities[which] @ r


@dataclass(frozen=True, slots=True)
class NearMirror:
    """What :func:`near_mirror` found and did.

    Attributes
    ----------
    positions, covariance, velocities
        The estimates, those moved reflected (velocities None if none were given).
    moved : (...,) bool
        Estimates on the wrong side of the prior, replaced by their mirror image.
    ambiguous : (...,) bool
        Estimates whose mirror the ranges do not resolve and no prior does.
    side : Side or None
        The prior applied: the stated one, or ABOVE for a (nearly) horizontal plane.
    """

    positions: FloatArray
    covariance: FloatArray
    velocities: FloatArray | None
    moved: BoolArray
    ambiguous: BoolArray
    side: Side | None


def near_mirror(
    anchors: npt.ArrayLike,
    positions: npt.ArrayLike,
    covariance: npt.ArrayLike,
    sigma: float,
    side: Side | str | None = None,
    velocities: npt.ArrayLike | None = None,
    *,
    dims: int = 3,
    bias_sigma: float = 0.0,
    plane: MirrorPlane | None = None,
) -> NearMirror:
    """Estimates whose mirror across the anchors' best-fit plane the ranges cannot tell apart.

    The mirror of a place x across the plane (c, n) is ``x' = x - 2 ((x - c) . n) n``. Its range to anchor
    m differs from x's by at most twice the anchor's distance h_m from the plane (|x' - a_m| = |x - a_m'|,
    a_m' the anchor's own mirror), so when ``sum_m (2 h_m)² / (sigma² + bias_sigma²)`` is below
    MIRROR_RESOLVED_Q no place resolves its mirror with one range to each anchor: the layout is flat for
    these radios (floor anchors on tripods; a 2.5 m spread in height is not). Only then are estimates
    looked at, and one is unresolved when ``k q < MIRROR_RESOLVED_Q``, with
    ``q = sum_m (|x - a_m| - |x' - a_m|)² / (sigma² + bias_sigma²)`` what one set of ranges says and
    ``k >= 1`` the sets the estimate's information along n amounts to (``n^T P^+ n`` over one set's
    ``sum_m (u_m . n)² / sigma²``, P the estimator's own covariance before any bias floor: 1 for a fix,
    more for a track whose covariance holds ranges over time). For those, the prior decides: an estimate on
    the wrong side of ``side`` (default ABOVE when the plane is within 10 degrees of horizontal: floor
    anchors and a flying tag) becomes its mirror, position, covariance ``R P R`` and velocity ``R v``
    (R = I - 2 n n^T); without a prior it is ``ambiguous``. All anchors are taken, as the bias floor takes
    them (a fix that heard only some of them may be weaker than judged); exactly coplanar subsets are the
    solvers' own concern (:func:`resolve_side`). With ``dims = 2`` (height known) the mirror is across the
    anchors' best-fit line in the horizontal plane (nearly collinear anchors) and is only ever flagged.

    Parameters
    ----------
    anchors : (M, 3) float, m
    positions : (..., 3) float, m
    covariance : (..., 3, 3) float, m²
    sigma : float
        Standard deviation of a range's noise, m.
    side : Side, {"above", "below"} or None
    velocities : (..., 3) float, m/s, optional
    dims : {2, 3}
    bias_sigma : float
        Standard deviation of a link's steady bias, m.
    plane : MirrorPlane, optional
        :func:`mirror_plane` of the anchors, if it is at hand (a live session computes it once).
    """
    a = np.asarray(anchors, dtype=np.float64)
    p = np.array(positions, dtype=np.float64)
    cov = np.array(covariance, dtype=np.float64)
    vel = None if velocities is None else np.array(velocities, dtype=np.float64)
    none = np.zeros(p.shape[:-1], bool)
    pl = plane if plane is not None else mirror_plane(a, dims)
    chosen = (
        _near_side_prior(pl.normal, Side.parse(side) if side is not None else None) if dims == 3 else None
    )
    spread = sigma**2 + bias_sigma**2
    if not nearly_flat(pl, spread):
        return NearMirror(p, cov, vel, none, none, chosen)
    off = np.einsum("...i,i->...", p - pl.centroid, pl.normal)
    mirror = p - 2.0 * off[..., None] * pl.normal
    diff = p[..., None, :] - a
    with np.errstate(divide="ignore", invalid="ignore"):
        dist = np.linalg.norm(diff, axis=-1)
        q = np.sum((dist - np.linalg.norm(mirror[..., None, :] - a, axis=-1)) ** 2, axis=-1) / spread
        one_set = np.sum((np.einsum("...mi,i->...m", diff, pl.normal) / dist) ** 2, axis=-1) / sigma**2
    finite: BoolArray = np.asarray(np.isfinite(p).all(axis=-1) & np.isfinite(cov).all(axis=(-1, -2)))
    safe = np.where(finite[..., None, None], cov, np.eye(3))
    along = np.einsum("i,...ij,j->...", pl.normal, np.linalg.pinv(safe, hermitian=True), pl.normal)
    with np.errstate(divide="ignore", invalid="ignore"):
        # In the plane itself one set says nothing along n (one_set = 0) and the mirror is the estimate.
        seen = np.maximum(along / one_set, 1.0) * q
    unresolved = np.asarray(finite & np.isfinite(seen) & (seen < MIRROR_RESOLVED_Q), dtype=bool)
    if chosen is None:
        return NearMirror(p, cov, vel, none, unresolved, None)
    moved = np.asarray(unresolved & ((off < 0) if chosen is Side.ABOVE else (off > 0)), dtype=bool)
    reflect_across(pl.centroid, pl.normal, p, cov, moved, vel)
    return NearMirror(p, cov, vel, moved, none, chosen)
