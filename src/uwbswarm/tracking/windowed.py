"""Windowed per-fix positions of a tracker run: the starts of its tracks and the checks of its outputs.

A tag's windowed fix at time T uses the latest range to each anchor not older than ``max_age``
(:func:`uwbswarm.solvers.window.latest_in_window`) and the robust per-fix solver. :class:`WindowedFixes`
judges each fix before a tracker may use it (:meth:`WindowedFixes.fixes`), finds a tag's first usable start
at or after a time (:meth:`WindowedFixes.first_fix`) and gives the fix of every output time in one solve
(:meth:`WindowedFixes.checks`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import BoolArray, FloatArray, IntArray
from uwbswarm.estimate import Status
from uwbswarm.solvers import FixResult, solve
from uwbswarm.solvers.minima import SidePrior, other_minima
from uwbswarm.solvers.mirror import TrackMirror, reflect_across, resolve_side
from uwbswarm.solvers.window import latest_in_window

if TYPE_CHECKING:
    from uwbswarm.tracking.stream import RangeStream, StreamOptions

__all__ = ["CONTRADICTED", "MISFIT", "START_MAX_RESIDUAL_SCALE", "START_VELOCITY_SIGMA", "WindowedFixes"]

#: Velocity standard deviation of a new track, m/s (the tag may already be moving).
START_VELOCITY_SIGMA = 2.0
#: How a check fix's ranges disagree with the anchors (:func:`_start_quality`): CONTRADICTED, a position whose
#: residuals lie beyond START_MAX_RESIDUAL_SCALE sigmas (RMS) after the robust solver left out what NLOS
#: ranges it could (no track starts there, and a tag without one says INCONSISTENT, not TOO_FEW_RANGES);
#: MISFIT, a fix within them that fails its residual test (INCONSISTENT). The row of a track is INCONSISTENT
#: at a CONTRADICTED check, and at a MISFIT one while the track gates ranges: a track that holds out the
#: ranges it cannot fit would say OK (with an anchor 3 m off, a smoothed track fitted 4-5 of 8 ranges and
#: said OK 0.87 m off at sigmas of 0.06-0.09 m). A MISFIT alone is not enough: a window's ranges are up to
#: max_age apart, and a fast tag's fix fails its test from the motion (6 m/s, max_age 0.2 s: 13 % of checks).
CONTRADICTED = 2
MISFIT = 1
#: Largest RMS normalised residual, sqrt(cost / dof), of a fix that may start a track: biased ranges (a few
#: tenths of a metre, 3-5 sigma) still start one; a fix bent by a gross range (hundreds of sigma) does not.
START_MAX_RESIDUAL_SCALE = 10.0
# Candidate start fixes tried per batch (doubling while none is usable).
_START_BATCH = 16


class WindowedFixes:
    """Windowed per-fix positions of one run: the starts of tracks and the checks of their outputs."""

    def __init__(
        self,
        anchors: FloatArray,
        stream: RangeStream,
        opts: StreamOptions,
        n_tags: int,
        inter: tuple[FloatArray, IntArray, IntArray, FloatArray] | None = None,
        mirror: TrackMirror | None = None,
    ) -> None:
        self.anchors = anchors
        self.inter = inter  # (t, a, b, range) of the inter-tag ranges in the window
        self.opts = opts
        # The noise scale the fixes are solved and judged at: the ranges' own where they carry one (live
        # gives every range the scale it measures as it runs; judged at the prior 0.1 m, ranges of 0.25 m
        # failed the residual test in half its windows), else the options'.
        own = stream.sigma[np.isfinite(stream.sigma)] if stream.sigma is not None else np.zeros(0)
        self.sigma = float(np.median(own)) if own.size else opts.sigma
        self.m = len(anchors)
        # Every anchor in one plane, or flat for these radios (on tripods): the mirror stays. ``mirror`` is
        # the tracker's :func:`track_mirror` of these anchors and options.
        self.mirror = mirror
        self.flat = self.mirror is not None
        self._prior = SidePrior.of_mirror(mirror)
        self.per_tag = [np.flatnonzero(stream.tag == k) for k in range(n_tags)]
        self.stream = stream
        # First fixes found, by (tag, time from): trackers at other q that share these fixes ask again.
        self._first: dict[tuple[int, float], tuple[float, FloatArray, FloatArray, bool] | None] = {}

    def fixes(
        self, k: int, times: FloatArray
    ) -> tuple[npt.NDArray[np.bool_], FloatArray, FloatArray, npt.NDArray[np.bool_]]:
        """(usable (n,), positions (n, 3), covariances (n, 3, 3), ambiguous (n,)) of tag k at ``times``.

        Usable: a position with a finite covariance, residuals within START_MAX_RESIDUAL_SCALE sigmas (RMS),
        and no mirror unless the anchors of the scene are all coplanar (then ``ambiguous``); with a
        ``side`` prior the mirror is chosen. The covariance is scaled by the residuals' chi-square per
        degree of freedom (when above 1) and widened by the motion inside the window.
        """
        return self._judge(self._snapshot(k, times), self._heights(k, times))[:4]

    def _snapshot(self, k: int, times: FloatArray) -> FloatArray:
        """(n, M) latest range of tag k to each anchor in the window ending at each time (NaN: none)."""
        s, rows = self.stream, self.per_tag[k]
        if len(rows) == 0:
            return np.full((len(times), self.m), np.nan)
        return latest_in_window(s.t[rows], s.anchor[rows], s.range_m[rows], times, self.m, self.opts.max_age)

    def _judge(
        self, snap: FloatArray, heights: FloatArray | None
    ) -> tuple[npt.NDArray[np.bool_], FloatArray, FloatArray, npt.NDArray[np.bool_], IntArray]:
        """(usable, positions, covariances, ambiguous, misfit) of the snapshots (see :meth:`fixes`; misfit:
        :func:`_start_quality`)."""
        opts = self.opts
        n = len(snap)
        usable = np.zeros(n, dtype=bool)
        pos = np.full((n, 3), np.nan)
        cov = np.full((n, 3, 3), np.nan)
        amb = np.zeros(n, dtype=bool)
        misfit = np.zeros(n, dtype=np.int64)
        if n == 0:
            return usable, pos, cov, amb, misfit
        for h in np.unique(heights) if heights is not None else [None]:
            sel = np.ones(n, bool) if h is None else heights == h
            fix = solve(self.anchors, snap[sel], sigma=self.sigma, height=None if h is None else float(h))
            # A start of few ranges may sit in the other valley (a window of 4 of 6 anchors, the tag near the
            # plane of three): moved to the better one, or AMBIGUOUS, as solve's fixes are.
            fix = other_minima(
                self.anchors,
                snap[sel],
                fix,
                self.sigma,
                None if h is None else float(h),
                prior=self._prior if h is None else None,
            ).fix
            good, fcov, bad = _start_quality(fix, 2 if h is not None else 3, opts.max_age, with_mirror=True)
            p, status = fix.positions, fix.status
            if opts.side is not None:
                p, status = resolve_side(self.anchors, p, status, fix.used, opts.side)
            if self.mirror is not None and not self.mirror.exact and h is None:
                # Nearly coplanar: no solver sees the mirror, so the prior is applied here, or it is flagged.
                p, fcov, status = self._near_side(p, fcov, status)
            mirror = status == Status.AMBIGUOUS
            if not self.flat:
                good &= ~mirror  # only the window's anchors are coplanar: wait for a fix without a mirror
            idx = np.flatnonzero(sel)
            usable[idx], pos[idx], amb[idx], cov[idx], misfit[idx] = good, p, mirror, fcov, bad
        return usable, pos, cov, amb, misfit

    def _near_side(
        self, p: FloatArray, cov: FloatArray, status: npt.NDArray[np.int64]
    ) -> tuple[FloatArray, FloatArray, npt.NDArray[np.int64]]:
        """Fixes across a nearly coplanar layout's best-fit plane: on the prior's side (position and
        covariance reflected), or AMBIGUOUS without a prior."""
        assert self.mirror is not None
        centre, normal, side, _ = self.mirror
        off = (p - centre) @ normal
        finite = np.isfinite(off)
        if side is None:
            return p, cov, np.where(finite & (status == Status.OK), int(Status.AMBIGUOUS), status)
        wrong = finite & ((off < 0) if side == "above" else (off > 0))
        p, cov = p.copy(), cov.copy()
        reflect_across(centre, normal, p, cov, wrong)
        return p, cov, status

    def cooperative_fix(
        self, k: int, t: float, x: FloatArray, p: FloatArray, t_state: FloatArray, live: BoolArray
    ) -> tuple[FloatArray, FloatArray] | None:
        """(position (3,), covariance (3, 3)) of tag k at t from its latest ranges to the anchors and to the
        tags that have live tracks (their positions predicted to t, their variance along the line of sight
        added to the range's), or None when that is no usable fix either."""
        assert self.inter is not None  # called only with inter-tag ranges
        it, ia, ib, ir = self.inter
        mine = ((ia == k) | (ib == k)) & (it <= t) & (it > t - self.opts.max_age)
        other = np.where(ia[mine] == k, ib[mine], ia[mine])
        usable = live[other]
        if not usable.any():
            return None
        order = np.argsort(it[mine][usable], kind="stable")
        last: dict[int, float] = {}
        for j, r in zip(other[usable][order].tolist(), ir[mine][usable][order].tolist(), strict=True):
            last[j] = r  # the newest range to each neighbour
        nbrs = np.array(sorted(last), dtype=np.int64)
        dt = (t - t_state[nbrs])[:, None]
        where = x[nbrs, :3] + dt * x[nbrs, 3:]
        var = np.trace(p[nbrs, :3, :3], axis1=1, axis2=2) / 3.0
        anchors = np.concatenate([self.anchors, where])
        snap = np.concatenate([self._snapshot(k, np.array([t]))[0], [last[j] for j in nbrs.tolist()]])
        own = self.sigma if self.opts.inter_sigma is None else self.opts.inter_sigma
        sigma = np.concatenate([np.full(self.m, self.sigma), np.sqrt(own**2 + var)])
        fix = solve(anchors, snap[None], sigma=sigma[None])
        good, cov, _ = _start_quality(fix, 3, self.opts.max_age, with_mirror=False)
        return (fix.positions[0].copy(), cov[0]) if good[0] else None

    def first_fix(self, k: int, t_from: float) -> tuple[float, FloatArray, FloatArray, bool] | None:
        """(time, position (3,), covariance (3, 3), ambiguous) of tag k's first usable fix at or after t."""
        if (k, t_from) not in self._first:
            self._first[(k, t_from)] = self._find_first(k, t_from)
        return self._first[(k, t_from)]

    def _find_first(self, k: int, t_from: float) -> tuple[float, FloatArray, FloatArray, bool] | None:
        t_k = self.stream.t[self.per_tag[k]]
        at = int(np.searchsorted(t_k, t_from, side="left"))
        batch = _START_BATCH
        while at < len(t_k):
            cand = np.unique(t_k[at : at + batch])
            usable, pos, cov, amb = self.fixes(k, cand)
            if usable.any():
                i = int(np.flatnonzero(usable)[0])
                return float(cand[i]), pos[i], cov[i], bool(amb[i])
            at += batch
            batch *= 2
        return None

    def checks(
        self, out_t: FloatArray, n_tags: int
    ) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_], IntArray]:
        """Check fixes at every output, in output-event order (row ``n * K + k``), in one solve: (positions,
        covariances, usable as a check, misfit: how the ranges there disagree with the anchors)."""
        n = len(out_t)
        s = self.stream
        # One search over every tag's links (tag * M + anchor) rather than one call per tag.
        links = s.tag * self.m + s.anchor
        keep = s.tag < n_tags
        snap = latest_in_window(
            s.t[keep], links[keep], s.range_m[keep], out_t, n_tags * self.m, self.opts.max_age
        ).reshape(n * n_tags, self.m)
        heights = None
        if self.stream.height is not None or self.opts.height is not None:
            per_tag = [self._heights(k, out_t) for k in range(n_tags)]
            heights = np.stack(per_tag, axis=1).reshape(-1)  # type: ignore[arg-type]
        usable, pos, cov, amb, misfit = self._judge(snap, heights)
        return np.nan_to_num(pos), np.nan_to_num(cov), usable & ~amb, misfit

    def _heights(self, k: int, cand: FloatArray) -> FloatArray | None:
        if self.stream.height is not None:
            rows = self.per_tag[k]
            idx = np.clip(np.searchsorted(self.stream.t[rows], cand, side="right") - 1, 0, len(rows) - 1)
            return np.asarray(self.stream.height[rows][idx], dtype=np.float64)
        if self.opts.height is not None:
            return np.full(len(cand), self.opts.height)
        return None


def _start_quality(
    fix: FixResult, dims: int, max_age: float, *, with_mirror: bool
) -> tuple[npt.NDArray[np.bool_], FloatArray, IntArray]:
    """Which fixes may start or check a track, the covariance they are trusted with, and how far the ranges
    disagree with the anchors (:data:`CONTRADICTED` or :data:`MISFIT` where they do, else 0). A track is
    no better than ranges that cannot be fitted together (an anchor surveyed metres off).

    Usable: a position with a finite covariance, status OK or INCONSISTENT (AMBIGUOUS too when the caller
    resolves mirrors), residuals within START_MAX_RESIDUAL_SCALE sigmas (RMS). The covariance is scaled by
    the residuals' chi-square per degree of freedom (when above 1) and widened by the motion inside the
    window (START_VELOCITY_SIGMA over ``max_age``).
    """
    dof = np.maximum(fix.n_used - dims, 1)
    statuses = (
        (Status.OK, Status.INCONSISTENT, Status.AMBIGUOUS)
        if with_mirror
        else (Status.OK, Status.INCONSISTENT)
    )
    placed = fix.ok & np.isfinite(fix.covariance).all(axis=(1, 2))
    fits = fix.cost <= START_MAX_RESIDUAL_SCALE**2 * dof
    good = placed & np.isin(fix.status, statuses) & fits
    scale = np.maximum(1.0, np.where(np.isfinite(fix.cost), fix.cost, 0.0) / dof)
    widen = (START_VELOCITY_SIGMA * max_age) ** 2 * np.eye(3)
    cov = np.nan_to_num(fix.covariance) * scale[:, None, None] + widen
    misfit = np.where(
        placed & ~fits, CONTRADICTED, np.where(good & (fix.status == Status.INCONSISTENT), MISFIT, 0)
    )
    return np.asarray(good, dtype=bool), cov, misfit.astype(np.int64)
