"""A fix's other minimum: the second place that fits its ranges, for fixes with little redundancy.

Three spheres meet in two points, mirror images across the plane through their centres (in 2-D, two circles
across the line through theirs). With one or two ranges beyond the minimum, the ranges to the other
anchors are all that tell the two apart, and when those anchors lie near the plane of the first three (a
window that heard 4 of 6 anchors, the tag near the plane of three of them) their ranges differ between the
two places by less than their noise: the cost has a second valley, Gauss-Newton ends in whichever its start
leads to, and the covariance at either one says nothing of the other. The solvers' coplanar check cannot see
it (the anchors are not coplanar) nor can a residual test at one degree of freedom.

:func:`other_minima` looks for it where it can hide: each OK fix with at most MAX_REDUNDANCY ranges beyond
the minimum is reflected across the plane of every triple (2-D: pair) of the anchors it used, and each
image is refined by Levenberg-Marquardt on the same ranges. A refined image outside the fix's own region
(Mahalanobis distance² beyond chi-square's DISTINCT_ALPHA point) is another minimum. When one fits better
the fix moves there; when the better of the two is not LIKELIER times likelier than the other (their
chi-square costs differ by less than ``2 ln LIKELIER``), no range resolves them and the fix is AMBIGUOUS.

Written here rather than taken from a library: scipy's optimisers solve one problem per call from one start
and return one minimum, and these are thousands of 3-unknown problems with a few starts each; the search
reuses the solvers' own compiled Levenberg-Marquardt loop.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
from scipy.special import chdtri

from uwbswarm.arrays import BoolArray, FloatArray, IntArray
from uwbswarm.estimate import Status
from uwbswarm.geometry import SigmaLike
from uwbswarm.solvers._profile import profile_kernel
from uwbswarm.solvers.gauss_newton import lm_iterate_cost, settled
from uwbswarm.solvers.linear import mask_patterns
from uwbswarm.solvers.result import FixResult, Problem, finish, prepare

if TYPE_CHECKING:
    from uwbswarm.solvers.mirror import TrackMirror

__all__ = [
    "DISTINCT_ALPHA",
    "LIKELIER",
    "MAX_REDUNDANCY",
    "OtherMinima",
    "Settled",
    "SidePrior",
    "Widened",
    "other_minima",
    "profile_widened",
    "settle",
]

#: Fixes with at most this many ranges beyond the minimum (dims + 1) are searched. From the last table of
#: ``benchmarks/bench_honesty.py`` (a tag hearing 4, 5 or 6 of 6 anchors in a 12 x 9 m room, 0.3 m noise,
#: every redundancy searched): a second minimum within the likelihood ratio below was found for 27 % of the
#: OK fixes with 4 ranges, 8.4 % with 5 and 0.9 % with 6; a search of 6 ranges costs 20 refits per fix.
MAX_REDUNDANCY = 2

#: The better of two minima is trusted when it is 99 times likelier than the other: their chi-square costs
#: differ by at least ``2 ln 99 = 9.19`` (equal prior odds; a wrong choice 1 in 100).
LIKELIER = 99.0

#: A refined image is another minimum when it lies outside the fix's own 99.9 % region (chi-square with
#: the fix's unknowns as degrees of freedom); inside it the covariance already holds it.
DISTINCT_ALPHA = 0.001

#: Limits of each image's Levenberg-Marquardt refit: the solvers' own defaults (iterations, step in m).
REFIT_ITER = 20
REFIT_TOL_M = 1e-6

#: A triple of anchors spans a plane when the area of their triangle is above this (m²); a nearly collinear
#: triple has no mirror to give.
MIN_AREA_M2 = 1e-3


@dataclass(frozen=True, slots=True)
class SidePrior:
    """A stated side of a plane (world point, unit normal, +1: the side the normal points to, -1: the other):
    an image on the other side is not a place the tag can be (a flying tag above floor anchors)."""

    point: FloatArray
    normal: FloatArray
    sign: float

    @classmethod
    def of_layout(cls, anchors: npt.ArrayLike, sigma: float, side: str | None) -> SidePrior | None:
        """The side prior that resolves the anchors' own mirror (:func:`uwbswarm.solvers.mirror.track_mirror`
        at range deviation ``sigma``, m): the stated side of coplanar or nearly flat anchors, or ABOVE a
        nearly flat horizontal layout; None where there is none."""
        from uwbswarm.solvers.mirror import track_mirror

        return cls.of_mirror(track_mirror(anchors, sigma, side))

    @classmethod
    def of_mirror(cls, mirror: TrackMirror | None) -> SidePrior | None:
        """The side prior of a tracker's mirror (:class:`uwbswarm.solvers.mirror.TrackMirror`), or None
        where it has no side (or there is no mirror)."""
        from uwbswarm.solvers.mirror import Side

        if mirror is None or mirror.side is None:
            return None
        return cls(mirror.point, mirror.normal, 1.0 if Side.parse(mirror.side) is Side.ABOVE else -1.0)

    def allows(self, positions: FloatArray) -> BoolArray:
        """(B,) bool: positions (B, 3) on the stated side (or on the plane)."""
        off = (positions - self.point) @ self.normal
        return np.asarray(self.sign * off >= 0.0, dtype=bool)


@dataclass(frozen=True, slots=True)
class OtherMinima:
    """What :func:`other_minima` found and did.

    Attributes
    ----------
    fix : FixResult
        The fixes, those moved to their better minimum re-finished there, the unresolved ones AMBIGUOUS.
    moved : (...,) bool
        Fixes whose other minimum fit better: they are there now.
    ambiguous : (...,) bool
        Fixes whose other minimum fits nearly as well (now AMBIGUOUS).
    distance : (...,) float64, m
        Distance to the other minimum (NaN where none was found).
    """

    fix: FixResult
    moved: BoolArray
    ambiguous: BoolArray
    distance: FloatArray


def _planes(a: FloatArray, idx: IntArray) -> tuple[FloatArray, FloatArray]:
    """Points (C, dims) and unit normals (C, dims) of the planes (2-D: lines) through each dims-subset of the
    anchors ``idx`` (coordinates ``a`` (M, dims)); subsets that span none are left out."""
    dims = a.shape[1]
    combos = np.array(list(itertools.combinations(idx.tolist(), dims)), dtype=np.int64)
    p0 = a[combos[:, 0]]
    if dims == 3:
        n = np.cross(a[combos[:, 1]] - p0, a[combos[:, 2]] - p0)
        size = 0.5 * np.linalg.norm(n, axis=1)
    else:
        u = a[combos[:, 1]] - p0
        n = np.column_stack([-u[:, 1], u[:, 0]])
        size = np.linalg.norm(n, axis=1) ** 2  # a segment of length L "spans" L² like an area
    keep = size > MIN_AREA_M2
    n = n[keep] / np.linalg.norm(n[keep], axis=1, keepdims=True)
    return p0[keep], n


def other_minima(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    fix: FixResult,
    sigma: SigmaLike | None = None,
    height: float | None = None,
    *,
    prior: SidePrior | None = None,
    skip: npt.ArrayLike | None = None,
    max_redundancy: int = MAX_REDUNDANCY,
    max_iter: int = REFIT_ITER,
    tol: float = REFIT_TOL_M,
) -> OtherMinima:
    """The fixes of ``ranges`` with their other minimum looked for (see the module docstring).

    Parameters
    ----------
    anchors : (M, 3) float, m
    ranges : (..., M) float, m
        The ranges ``fix`` was solved from (its ``used`` mask says which entered it).
    fix : FixResult
        Fixes of any per-epoch method, at the same ``sigma`` and ``height``.
    sigma, height
        As the solver took them.
    prior : SidePrior, optional
        A stated side: images on the other side are not looked at, nor are fixes there (the side prior of
        the caller moves those).
    skip : (...,) bool, optional
        Fixes not to search: those a side prior already placed (their anchors coplanar, the mirror across
        them ruled out by it).
    max_redundancy : int
        Fixes with more ranges beyond the minimum are taken as they are.
    max_iter, tol
        Limits of each image's refinement.
    """
    prob = prepare(anchors, ranges, sigma, height)
    return _other_minima(prob, fix, prior, skip, max_redundancy, max_iter, tol)


def _other_minima(
    prob: Problem,
    fix: FixResult,
    prior: SidePrior | None,
    skip: npt.ArrayLike | None,
    max_redundancy: int,
    max_iter: int,
    tol: float,
) -> OtherMinima:
    b, dims = prob.b, prob.dims
    pos = fix.positions.reshape(b, 3)
    cov = fix.covariance.reshape(b, 3, 3)
    used = fix.used.reshape(b, prob.m)
    status = fix.status.reshape(b)
    cost = fix.cost.reshape(b)
    none = np.zeros(b, dtype=bool)
    distance = np.full(b, np.nan)
    unchanged = OtherMinima(fix, none.reshape(fix.status.shape), none.reshape(fix.status.shape), distance)
    redundancy = used.sum(axis=1) - dims
    look = (status == Status.OK) & np.isfinite(pos).all(axis=1) & np.isfinite(cov).all(axis=(1, 2))
    look &= (redundancy >= 1) & (redundancy <= max_redundancy)
    if prior is not None:
        look &= prior.allows(np.nan_to_num(pos))
    if skip is not None:
        look &= ~np.asarray(skip, dtype=bool).reshape(b)
    rows = np.flatnonzero(look)
    if not len(rows):
        return unchanged
    x = prob.from_world(pos[rows])
    pats, inv = mask_patterns(used[rows])
    owner, images = [], []
    for p, pattern in enumerate(pats):
        point, normal = _planes(prob.a, np.flatnonzero(pattern))
        mine = np.flatnonzero(inv == p)
        if not len(mine) or not len(point):
            continue
        off = np.einsum("fci,ci->fc", x[mine, None, :] - point[None], normal)
        image = x[mine, None, :] - 2.0 * off[..., None] * normal[None]
        owner.append(np.repeat(mine, len(point)))
        images.append(image.reshape(-1, dims))
    if not owner:
        return unchanged
    own = np.concatenate(owner)
    start = np.concatenate(images)
    sub = prob.rows(rows[own])
    w = np.where(used[rows[own]], sub.weights(), 0.0)
    xi, _, conv, ci = lm_iterate_cost(sub, start, w, max_iter, tol)
    conv = settled(sub, xi, w, conv)
    # Another minimum: a converged image outside the fix's own region (the cost is flat there, so an image
    # that came back to the fix ends inside it).
    diff = xi - x[own]
    inner = np.linalg.pinv(cov[rows[own], :dims, :dims], hermitian=True)
    d2 = np.einsum("ci,cij,cj->c", diff, inner, diff)
    other = conv & np.isfinite(ci) & (d2 > float(chdtri(dims, DISTINCT_ALPHA)))
    if prior is not None:
        other &= prior.allows(prob.to_world(xi))
    if not other.any():
        return unchanged
    # The best other minimum of each fix.
    best = np.full(len(rows), np.inf)
    np.minimum.at(best, own[other], ci[other])
    pick = np.full(len(rows), -1, dtype=np.int64)
    cand = np.flatnonzero(other)
    hit = cand[ci[cand] == best[own[cand]]]
    pick[own[hit]] = hit
    found = pick >= 0
    c0 = cost[rows]
    better = found & (best < c0)
    gap = np.abs(best - c0)
    unresolved = found & (gap < 2.0 * np.log(LIKELIER))
    sel = np.flatnonzero(found)
    distance[rows[sel]] = np.linalg.norm(xi[pick[sel]] - x[sel], axis=1)
    moved = none.copy()
    moved[rows[better]] = True
    ambiguous = none.copy()
    ambiguous[rows[unresolved]] = True
    out = fix
    if better.any():
        out = _moved_to(prob, fix, rows[better], xi[pick[better]])
    if unresolved.any():
        st = out.status.reshape(b).copy()
        st[rows[unresolved]] = int(Status.AMBIGUOUS)
        out = replace(out, status=st.reshape(fix.status.shape))
    shape = fix.status.shape
    return OtherMinima(out, moved.reshape(shape), ambiguous.reshape(shape), distance.reshape(shape))


def _moved_to(prob: Problem, fix: FixResult, rows: IntArray, x: FloatArray) -> FixResult:
    """``fix`` with the fixes ``rows`` (flat) re-finished at the internal points ``x``: their residuals,
    cost, covariance, condition and condition-judged status from there (the residual test passed at the
    higher cost it had, so it passes here)."""
    b, m = prob.b, prob.m
    sub = prob.rows(rows)
    used = fix.used.reshape(b, m)[rows]
    again = finish(sub, x, used, fix.status.reshape(b)[rows].copy(), fix.method)
    fields = {}
    for name in ("positions", "covariance", "residuals", "cost", "condition", "n_used", "status"):
        whole = getattr(fix, name)
        flat = whole.reshape(b, *whole.shape[len(fix.status.shape) :]).copy()
        flat[rows] = getattr(again, name).reshape(len(rows), *flat.shape[1:])
        fields[name] = flat.reshape(whole.shape)
    return replace(fix, **fields)


#: The profile scan of :func:`profile_widened`: steps per side, and how far it looks, in multiples of the
#: linear 95 % half-width along the weakest direction.
PROFILE_STEPS = 12
PROFILE_REACH = 4.0

#: Gauss-Newton iterations across the weakest direction at each step of the scan (warm-started from the
#: step before, so two suffice where the valley bends slowly).
PROFILE_ITER = 2


@dataclass(frozen=True, slots=True)
class Widened:
    """What :func:`profile_widened` did.

    Attributes
    ----------
    fix : FixResult
        The fixes with their covariance widened along the weakest direction where the cost's profile
        reaches farther than the linear covariance says, and ILL_CONDITIONED where it reaches past the
        scan.
    widened : (...,) bool
    unbounded : (...,) bool
        Fixes whose 95 % profile region runs past PROFILE_REACH linear half-widths (now ILL_CONDITIONED).
    """

    fix: FixResult
    widened: BoolArray
    unbounded: BoolArray


def profile_widened(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    fix: FixResult,
    sigma: SigmaLike | None = None,
    height: float | None = None,
) -> Widened:
    """Fixes whose covariance holds the 95 % likelihood region along its weakest direction.

    The inverse information at a fix is the region of a cost that is quadratic about it. Where the ranges
    see a direction weakly (the height, with anchors spread little in height against their distance) the
    information changes across the region itself: a fix above the anchors' heights sees its height better
    than a place among them, so the ellipse at a fix that noise lifted by 2 m is 0.4 m tall and the truth is
    5 sigma off (6 anchors in a 12 x 9 m room, 0.3 m noise, tests/solvers/test_minima.py: the linear
    ellipse held 90.7 % of the errors, the widened one 95.1 %). So the cost's profile is scanned along the
    weakest direction v (the largest eigenvalue lam of the covariance): at each step s the place is
    re-fitted across v (PROFILE_ITER Gauss-Newton steps), and the region ends where the cost exceeds the
    fix's by chi2_D(0.95). The projection of a Gaussian's region on v has half-width
    ``sqrt(chi2_D(0.95) lam)``; where the profile's farther side reaches e beyond that, lam becomes
    ``e² / chi2_D(0.95)`` (covariance ``+= (that - lam) v v^T``), so a quadratic cost changes nothing.
    Fixes whose region runs past PROFILE_REACH linear half-widths are ILL_CONDITIONED (the scan does not
    say how far it runs).
    """
    return _profile_widened(prepare(anchors, ranges, sigma, height), fix)


def _profile_widened(prob: Problem, fix: FixResult) -> Widened:
    from uwbswarm.estimate import CHI2_95

    b, dims, m = prob.b, prob.dims, prob.m
    shape = fix.status.shape
    pos = fix.positions.reshape(b, 3)
    cov = fix.covariance.reshape(b, 3, 3)
    used = fix.used.reshape(b, m)
    status = fix.status.reshape(b)
    none = np.zeros(b, dtype=bool)
    sub_cov = cov[:, :dims, :dims]
    look = (status == Status.OK) & np.isfinite(pos).all(axis=1) & np.isfinite(sub_cov).all(axis=(1, 2))
    rows = np.flatnonzero(look & (used.sum(axis=1) > dims))
    if not len(rows):
        return Widened(fix, none.reshape(shape), none.reshape(shape))
    limit = CHI2_95[dims]
    lam, vec = np.linalg.eigh(sub_cov[rows])
    v = vec[:, :, -1]  # (R, dims) the weakest direction
    across = vec[:, :, :-1]  # (R, dims, dims - 1)
    big = np.clip(lam[:, -1], 0.0, None)
    half = np.sqrt(limit * big)
    x0 = np.ascontiguousarray(prob.from_world(pos[rows]))
    d = np.where(used[rows], np.nan_to_num(prob.d[rows]), 0.0)
    w = np.where(used[rows], prob.weights()[rows], 0.0)
    reach = np.empty(len(rows))
    open_end = np.empty(len(rows), dtype=bool)
    c0 = np.ascontiguousarray(fix.cost.reshape(b)[rows])
    v, across = np.ascontiguousarray(v), np.ascontiguousarray(across)
    a, off = np.ascontiguousarray(prob.a), np.ascontiguousarray(prob.offset)
    profile_kernel(
        x0,
        v,
        across,
        half,
        c0,
        d,
        w,
        a,
        off,
        float(limit),
        PROFILE_STEPS,
        PROFILE_REACH,
        PROFILE_ITER,
        reach,
        open_end,
    )
    grow = np.maximum(reach**2 / limit - big, 0.0)
    wide = (grow > 0.0) & ~open_end
    widened = none.copy()
    unbounded = none.copy()
    widened[rows[wide]] = True
    unbounded[rows[open_end]] = True
    if not (wide.any() or open_end.any()):
        return Widened(fix, widened.reshape(shape), unbounded.reshape(shape))
    new_cov = cov.copy()
    vv = np.zeros((len(rows), 3))
    vv[:, :dims] = v
    add = np.where(wide | open_end, grow, 0.0)
    new_cov[rows] += add[:, None, None] * np.einsum("ri,rj->rij", vv, vv)
    new_status = status.copy()
    new_status[rows[open_end]] = int(Status.ILL_CONDITIONED)
    out = replace(fix, covariance=new_cov.reshape(fix.covariance.shape), status=new_status.reshape(shape))
    return Widened(out, widened.reshape(shape), unbounded.reshape(shape))


@dataclass(frozen=True, slots=True)
class Settled:
    """What :func:`settle` found: the fixes, and how many were moved to their other minimum, made
    AMBIGUOUS by it, widened along their cost's profile, and made ILL_CONDITIONED by it."""

    fix: FixResult
    moved: int
    ambiguous: int
    widened: int
    unbounded: int


def settle(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    fix: FixResult,
    sigma: SigmaLike | None = None,
    height: float | None = None,
    prior: SidePrior | None = None,
    skip: npt.ArrayLike | None = None,
) -> Settled:
    """:func:`other_minima` (``prior``, ``skip`` as there), then :func:`profile_widened`: per-epoch fixes
    whose status and covariance say what their ranges' cost says beyond its quadratic part. ``solve``'s
    windowed and epoch fixes and ``live``'s fixes are settled so."""
    prob = prepare(anchors, ranges, sigma, height)
    got = _other_minima(prob, fix, prior, skip, MAX_REDUNDANCY, REFIT_ITER, REFIT_TOL_M)
    wide = _profile_widened(prob, got.fix)
    return Settled(
        wide.fix,
        int(got.moved.sum()),
        int(got.ambiguous.sum()),
        int(wide.widened.sum()),
        int(wide.unbounded.sum()),
    )
