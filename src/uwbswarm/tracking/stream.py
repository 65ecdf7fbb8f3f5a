"""Track tags from asynchronous, time-stamped ranges: every range updates its tag at its own time.

This is the tracker of the pipeline (``uwbswarm solve --track ekf|smoother``): ranges come as a list of
``(t, tag, anchor, range)`` in any rhythm (LinkTrack tags in NODE_FRAME2/3, ROS bags, public datasets), with
optional inter-tag ranges ``(t, tag_a, tag_b, range)``. Each tag has a constant-velocity EKF (state
``[p; v]``, :mod:`uwbswarm.tracking.models`); the compiled loop in :mod:`uwbswarm.tracking._stream_kernel`
runs, in time order:

* **predict** the tag to the range's time, **update** with the range (scalar EKF update, the equations of
  :mod:`uwbswarm.tracking.ekf`), **gate** it by its normalised innovation squared (chi-square, 1 dof) and,
  inside the gate, down-weight it with a Huber weight beyond ``huber_c`` innovation sigmas (NLOS bursts);
* an **inter-tag range** updates both tags, each against the other's predicted position, whose variance
  along the line of sight adds to the range variance;
* at each **output time** predict every live tag there and write a row (the predict is exact for the CV
  model, so outputs do not change the estimate).

**Starts and restarts** need no 4 ranges at one instant: a tag without a live track starts at the first of
its ranges where the latest range to each anchor, not older than ``max_age``, gives a per-fix position
(:func:`uwbswarm.solvers.solve`, robust default, on :func:`uwbswarm.solvers.window.latest_in_window`), or
at a known start position (``x0``). A track is dropped after ``max_gap`` seconds without an accepted range
or after ``max_rejected`` gated ranges in a row, and starts again the same way.

**Smoothing** (``smooth=True``) keeps every filtered state (one node per range and per output) and runs
Rauch-Tung-Striebel backwards along each tag's chain: time and memory linear in the number of ranges (about
360 bytes per range).

Statuses of the output rows (:class:`uwbswarm.estimate.Status`): OK (ranges accepted since the last
output), GATED (all of them gated), PREDICTED (none came), TOO_FEW_RANGES (no track yet), AMBIGUOUS (the
track started from a fix with a coplanar-anchor mirror and no ``side`` prior chose between the two).

Defaults, from first principles: ``q = 1 m²/s³`` (:data:`~uwbswarm.tracking.models.DEFAULT_Q`, gentle
flight); gate probability 0.999 (a correct range is rejected once in 1,000); Huber 1.345 sigmas (95 %
efficiency on Gaussian noise); ``max_gap`` 2 s (the CV prediction's position std grows as
``sqrt(q dt³/3)``: 1.6 m after 2 s, beyond which a fresh fix is the better start).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.special import chdtri  # the chi-square quantile, without importing scipy.stats

from uwbswarm.errors import ConfigError, GeometryError
from uwbswarm.estimate import Estimates, Status
from uwbswarm.solvers import DEFAULT_SIGMA_M, solve
from uwbswarm.solvers.mirror import Side, anchor_plane, resolve_side
from uwbswarm.solvers.window import latest_in_window
from uwbswarm.tracking import _stream_kernel as kern
from uwbswarm.tracking.ekf import DEFAULT_GATE_PROB, HUBER_C
from uwbswarm.tracking.models import DEFAULT_MAX_GAP_S, DEFAULT_Q

__all__ = [
    "DEFAULT_MAX_GAP_S",
    "RangeStream",
    "StreamOptions",
    "StreamTrack",
    "track_stream",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: Velocity standard deviation of a new track, m/s (the tag may already be moving).
START_VELOCITY_SIGMA = 2.0
#: Gated ranges in a row, per anchor of the scene, after which a track counts as diverged.
REJECTED_PER_ANCHOR = 3
#: Largest RMS normalised residual, sqrt(cost / dof), of a fix that may start a track: biased ranges (a few
#: tenths of a metre, 3-5 sigma) still start one; a fix bent by a gross range (hundreds of sigma) does not.
START_MAX_RESIDUAL_SCALE = 10.0
#: False-alarm probability of the integrity check of one output against its windowed fix (chi-square, 3 dof
#: or 2 in 2-D) and the disagreements in a row that restart the track from the fix.
CHECK_FALSE_ALARM = 1e-4
CHECK_RUN = 3
# Candidate start fixes tried per batch (doubling while none is usable).
_START_BATCH = 16


@dataclass(frozen=True, slots=True)
class RangeStream:
    """Time-stamped ranges of K tags, in any order (sorted by :func:`track_stream`).

    Attributes
    ----------
    t : (R,) float64, s
    tag : (R,) int64
        Tag index 0 .. K-1.
    anchor : (R,) int64
        Anchor index 0 .. M-1.
    range_m : (R,) float64, m
    sigma : (R,) float64, m, or None
        Per-range standard deviation; default the options' ``sigma``.
    height : (R,) float64, m, or None
        Known height of the tag at each range (2-D tracking).
    inter_t, inter_a, inter_b, inter_range_m : (L,) arrays, or None
        Inter-tag ranges: time (s), the two tag indices, range (m).
    """

    t: FloatArray
    tag: IntArray
    anchor: IntArray
    range_m: FloatArray
    sigma: FloatArray | None = None
    height: FloatArray | None = None
    inter_t: FloatArray | None = None
    inter_a: IntArray | None = None
    inter_b: IntArray | None = None
    inter_range_m: FloatArray | None = None


@dataclass(frozen=True, slots=True)
class StreamOptions:
    """Options of :func:`track_stream` (defaults in the module docstring).

    Attributes
    ----------
    sigma : float, m
        Range standard deviation where the stream gives none.
    q : float, m²/s³
        Acceleration PSD of the CV model.
    gate_prob : float
        Probability of the chi-square innovation gate.
    huber_c : float
        Huber constant in innovation sigmas (0: plain EKF update).
    max_gap : float, s
    max_age : float, s
        Window of the start fixes (the latest range per anchor not older than this).
    height : float, m, or None
        Known constant height (2-D tracking); a per-range height is given in the stream instead.
    side : {"above", "below"} or None
        Prior that resolves the mirror of coplanar anchors at a start: the side of the anchors' plane
        (its normal pointing up, +z).
    smooth : bool
        Also run the RTS smoother.
    """

    sigma: float = DEFAULT_SIGMA_M
    q: float = DEFAULT_Q
    gate_prob: float = DEFAULT_GATE_PROB
    huber_c: float = HUBER_C
    max_gap: float = DEFAULT_MAX_GAP_S
    max_age: float = 0.2
    height: float | None = None
    side: str | None = None
    smooth: bool = False

    def __post_init__(self) -> None:
        for name in ("sigma", "max_gap", "max_age"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"tracker option {name} must be positive; got {value}")
        if not (np.isfinite(self.q) and self.q >= 0):
            raise ConfigError(f"tracker option q (process noise, m²/s³) must be >= 0; got {self.q}")
        if not 0.0 < self.gate_prob < 1.0:
            raise ConfigError(f"tracker option gate_prob must be in (0, 1); got {self.gate_prob}")
        if self.side is not None:
            object.__setattr__(self, "side", Side.parse(self.side))


@dataclass(frozen=True, slots=True)
class StreamTrack:
    """What :func:`track_stream` returns.

    Attributes
    ----------
    filtered : Estimates
        The EKF at the output times (causal).
    smoothed : Estimates or None
        The RTS smoother at the output times (``smooth=True``).
    nis : (R,) float64
        Normalised innovation squared of every range (NaN where the tag had no track), in the stream's
        original order.
    accepted : (R,) bool
        Ranges the filter used (inside the gate).
    starts : (K,) int64
        Track starts (first start and restarts) per tag.
    """

    filtered: Estimates
    smoothed: Estimates | None
    nis: FloatArray
    accepted: npt.NDArray[np.bool_]
    starts: IntArray


def _check(anchors: FloatArray, stream: RangeStream, n_tags: int) -> None:
    r = len(stream.t)
    for name in ("tag", "anchor", "range_m"):
        if len(getattr(stream, name)) != r:
            raise GeometryError(f"range stream: {name} has {len(getattr(stream, name))} rows; t has {r}")
    if not np.isfinite(stream.t).all():
        raise GeometryError("range stream: non-finite time")
    if r and (stream.tag.min() < 0 or stream.tag.max() >= n_tags):
        raise GeometryError(f"range stream: tag index outside 0..{n_tags - 1}")
    if r and (stream.anchor.min() < 0 or stream.anchor.max() >= len(anchors)):
        raise GeometryError(f"range stream: anchor index outside 0..{len(anchors) - 1}")


def _sorted(s: RangeStream, order: IntArray) -> RangeStream:
    def take(v: npt.NDArray[np.generic] | None) -> npt.NDArray[np.generic] | None:
        return None if v is None else np.asarray(v)[order]

    return RangeStream(
        np.asarray(s.t, dtype=np.float64)[order],
        np.asarray(s.tag, dtype=np.int64)[order],
        np.asarray(s.anchor, dtype=np.int64)[order],
        np.asarray(s.range_m, dtype=np.float64)[order],
        take(s.sigma),  # type: ignore[arg-type]
        take(s.height),  # type: ignore[arg-type]
        s.inter_t,
        s.inter_a,
        s.inter_b,
        s.inter_range_m,
    )


class _Fixer:
    """Windowed per-fix positions of one run: the starts of tracks and the checks of their outputs."""

    def __init__(self, anchors: FloatArray, stream: RangeStream, opts: StreamOptions, n_tags: int) -> None:
        self.anchors = anchors
        self.opts = opts
        self.m = len(anchors)
        self.flat = anchor_plane(anchors) is not None  # every anchor in one plane: the mirror stays
        self.per_tag = [np.flatnonzero(stream.tag == k) for k in range(n_tags)]
        self.stream = stream

    def fixes(
        self, k: int, times: FloatArray
    ) -> tuple[npt.NDArray[np.bool_], FloatArray, FloatArray, npt.NDArray[np.bool_]]:
        """(usable (n,), positions (n, 3), covariances (n, 3, 3), ambiguous (n,)) of tag k at ``times``.

        Usable: a position with a finite covariance, residuals within START_MAX_RESIDUAL_SCALE sigmas (RMS),
        and no mirror unless the anchors of the scene are all coplanar (then ``ambiguous``); with a
        ``side`` prior the mirror is chosen. The covariance is scaled by the residuals' chi-square per
        degree of freedom (when above 1) and widened by the motion inside the window.
        """
        opts, s, rows = self.opts, self.stream, self.per_tag[k]
        n = len(times)
        usable = np.zeros(n, dtype=bool)
        pos = np.full((n, 3), np.nan)
        cov = np.full((n, 3, 3), np.nan)
        amb = np.zeros(n, dtype=bool)
        if len(rows) == 0 or n == 0:
            return usable, pos, cov, amb
        snap = latest_in_window(s.t[rows], s.anchor[rows], s.range_m[rows], times, self.m, opts.max_age)
        heights = self._heights(k, times)
        for h in np.unique(heights) if heights is not None else [None]:
            sel = np.ones(n, bool) if h is None else heights == h
            fix = solve(self.anchors, snap[sel], sigma=opts.sigma, height=None if h is None else float(h))
            dof = np.maximum(fix.n_used - (2 if h is not None else 3), 1)
            fin = np.isfinite(fix.covariance).all(axis=(1, 2))
            good = (
                fix.ok
                & fin
                & np.isin(fix.status, (Status.OK, Status.INCONSISTENT, Status.AMBIGUOUS))
                & (fix.cost <= START_MAX_RESIDUAL_SCALE**2 * dof)
            )
            p, status = fix.positions, fix.status
            if opts.side is not None:
                p, status = resolve_side(self.anchors, p, status, fix.used, opts.side)
            mirror = status == Status.AMBIGUOUS
            if not self.flat:
                good &= ~mirror  # only the window's anchors are coplanar: wait for a fix without a mirror
            scale = np.maximum(1.0, np.where(np.isfinite(fix.cost), fix.cost, 0.0) / dof)
            widen = (START_VELOCITY_SIGMA * opts.max_age) ** 2 * np.eye(3)
            idx = np.flatnonzero(sel)
            usable[idx], pos[idx], amb[idx] = good, p, mirror
            cov[idx] = np.nan_to_num(fix.covariance) * scale[:, None, None] + widen
        return usable, pos, cov, amb

    def first_fix(self, k: int, t_from: float) -> tuple[float, FloatArray, FloatArray, bool] | None:
        """(time, position (3,), covariance (3, 3), ambiguous) of tag k's first usable fix at or after t."""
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

    def checks(self, out_t: FloatArray, n_tags: int) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_]]:
        """Check fixes at every output, in output-event order (row ``n * K + k``)."""
        n = len(out_t)
        x = np.zeros((n, n_tags, 3))
        p = np.zeros((n, n_tags, 3, 3))
        ok = np.zeros((n, n_tags), dtype=bool)
        for k in range(n_tags):
            usable, pos, cov, amb = self.fixes(k, out_t)
            ok[:, k] = usable & ~amb
            x[:, k] = np.nan_to_num(pos)
            p[:, k] = np.nan_to_num(cov)
        return x.reshape(n * n_tags, 3), p.reshape(n * n_tags, 3, 3), ok.reshape(-1)

    def _heights(self, k: int, cand: FloatArray) -> FloatArray | None:
        if self.stream.height is not None:
            rows = self.per_tag[k]
            idx = np.clip(np.searchsorted(self.stream.t[rows], cand, side="right") - 1, 0, len(rows) - 1)
            return np.asarray(self.stream.height[rows][idx], dtype=np.float64)
        if self.opts.height is not None:
            return np.full(len(cand), self.opts.height)
        return None


def track_stream(
    anchors: npt.ArrayLike,
    stream: RangeStream,
    out_times: npt.ArrayLike,
    n_tags: int,
    options: StreamOptions | None = None,
    *,
    tag_ids: npt.ArrayLike | None = None,
    key: str = "t",
    x0: npt.ArrayLike | None = None,
    x0_time: npt.ArrayLike | None = None,
    x0_sigma: npt.ArrayLike | float = 1.0,
) -> StreamTrack:
    """Track K tags from time-stamped ranges and report them at ``out_times``.

    Parameters
    ----------
    anchors : (M, 3) float, m
    stream : RangeStream
    out_times : (N,) float, s
        Output times (any order; sorted on output).
    n_tags : int
    options : StreamOptions, optional
    tag_ids : (K,) int, optional
        Ids written in the estimates (default 0 .. K-1).
    key : {"t", "epoch"}
        Key of the estimates.
    x0 : (K, 3) float, m, optional
        Known start positions (NaN rows: none); the tag starts there at ``x0_time`` (default its first
        range) with standard deviation ``x0_sigma`` (m, scalar or (K,)).

    Returns
    -------
    StreamTrack
    """
    opts = StreamOptions() if options is None else options
    a = np.asarray(anchors, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise GeometryError(f"anchors have shape {a.shape}; expected (M, 3)")
    _check(a, stream, n_tags)
    srt = np.argsort(stream.t, kind="stable")
    stream = _sorted(stream, srt)
    two_d = opts.height is not None or stream.height is not None
    ids = np.arange(n_tags, dtype=np.int64) if tag_ids is None else np.asarray(tag_ids, dtype=np.int64)
    out_t = np.sort(np.asarray(out_times, dtype=np.float64))
    n_out = len(out_t)
    r = len(stream.t)
    sig = np.full(r, opts.sigma) if stream.sigma is None else np.asarray(stream.sigma, dtype=np.float64)
    hgt = (
        np.zeros(r)
        if not two_d
        else (
            np.full(r, opts.height) if stream.height is None else np.asarray(stream.height, dtype=np.float64)
        )
    )
    n_inter = 0 if stream.inter_t is None else len(stream.inter_t)
    # One event list: anchor ranges, inter-tag ranges, then one output per (time, tag).
    ev_t = np.concatenate([stream.t, [] if n_inter == 0 else stream.inter_t, np.repeat(out_t, n_tags)])
    ev_kind = np.concatenate(
        [np.full(r, kern.EV_ANCHOR), np.full(n_inter, kern.EV_INTER), np.full(n_out * n_tags, kern.EV_OUTPUT)]
    ).astype(np.int64)
    ev_tag = np.concatenate(
        [stream.tag, [] if n_inter == 0 else stream.inter_a, np.tile(np.arange(n_tags), n_out)]
    ).astype(np.int64)
    ev_other = np.concatenate(
        [stream.anchor, [] if n_inter == 0 else stream.inter_b, np.arange(n_out * n_tags)]
    ).astype(np.int64)
    ev_z = np.concatenate(
        [stream.range_m, [] if n_inter == 0 else stream.inter_range_m, np.zeros(n_out * n_tags)]
    )
    inter_sig = np.full(n_inter, opts.sigma)
    ev_sig = np.concatenate([sig, inter_sig, np.zeros(n_out * n_tags)])
    ev_h = np.concatenate([hgt, np.full(n_inter, np.nan), np.full(n_out * n_tags, np.nan)])
    order = np.lexsort((ev_kind == kern.EV_OUTPUT, ev_t))  # by time; at equal times ranges first
    ev_t, ev_kind, ev_tag, ev_other, ev_z, ev_sig, ev_h = (
        np.ascontiguousarray(v[order]) for v in (ev_t, ev_kind, ev_tag, ev_other, ev_z, ev_sig, ev_h)
    )
    e_total = len(order)

    k = n_tags
    x = np.zeros((k, 6))
    p = np.zeros((k, 6, 6))
    t_state = np.zeros(k)
    t_acc = np.zeros(k)
    live = np.zeros(k, dtype=np.bool_)
    n_rej = np.zeros(k, dtype=np.int64)
    amb = np.zeros(k, dtype=np.bool_)
    pend = np.full(k, -1, dtype=np.int64)
    pend_x = np.zeros((k, 6))
    pend_p = np.zeros((k, 6, 6))
    pend_prior = np.zeros(k, dtype=np.bool_)
    cnt_used = np.zeros(k, dtype=np.int64)
    cnt_gated = np.zeros(k, dtype=np.int64)
    # One node per event, two per inter-tag range, one more per prior start (x0) that keeps its event.
    n_rec = (e_total + n_inter + k) if opts.smooth else 1
    n_nodes = np.zeros(1, dtype=np.int64)
    last_node = np.full(k, -1, dtype=np.int64)
    rec_tag = np.zeros(n_rec, dtype=np.int64)
    rec_prev = np.full(n_rec, -1, dtype=np.int64)
    rec_t = np.zeros(n_rec)
    rec_x = np.zeros((n_rec, 6))
    rec_p = np.zeros((n_rec, 6, 6))
    ev_nis = np.full(e_total, np.nan)
    ev_acc = np.zeros(e_total, dtype=np.bool_)
    out_node = np.full(n_out * k, -1, dtype=np.int64)
    out_x = np.full((n_out * k, 6), np.nan)
    out_p = np.full((n_out * k, 6, 6), np.nan)
    out_used = np.zeros(n_out * k, dtype=np.int64)
    out_status = np.full(n_out * k, int(Status.TOO_FEW_RANGES), dtype=np.int64)
    starts = np.zeros(k, dtype=np.int64)

    def set_start(
        tag: int, t0: float, pos: FloatArray, cov: FloatArray, ambiguous: bool, prior: bool = False
    ) -> None:
        first = int(np.searchsorted(ev_t, t0, side="left"))
        mine = np.flatnonzero(ev_tag[first:] == tag)
        pend[tag] = first + int(mine[0]) if len(mine) else e_total
        pend_x[tag] = np.concatenate([pos, np.zeros(3)])
        pend_p[tag] = np.zeros((6, 6))
        pend_p[tag][:3, :3] = 0.5 * (cov + cov.T)
        pend_p[tag][3:, 3:] = START_VELOCITY_SIGMA**2 * np.eye(3)
        amb[tag] = ambiguous
        pend_prior[tag] = prior
        starts[tag] += 1

    if x0 is not None:
        xs = np.asarray(x0, dtype=np.float64)
        if xs.shape != (k, 3):
            raise GeometryError(f"x0 has shape {xs.shape}; expected ({k}, 3)")
        s0 = np.broadcast_to(np.asarray(x0_sigma, dtype=np.float64), (k,))
        t0s = None if x0_time is None else np.broadcast_to(np.asarray(x0_time, dtype=np.float64), (k,))
        for tag in range(k):
            if np.isfinite(xs[tag]).all():
                t0 = float(t0s[tag]) if t0s is not None else -np.inf
                set_start(tag, t0, xs[tag], float(s0[tag]) ** 2 * np.eye(3), False, prior=True)

    fixer = _Fixer(a, stream, opts, k)
    chk_x, chk_p, chk_ok = fixer.checks(out_t, k)
    chk_gate = float(chdtri(2 if two_d else 3, CHECK_FALSE_ALARM))
    n_bad = np.zeros(k, dtype=np.int64)
    gate = float(chdtri(1, 1.0 - opts.gate_prob))
    max_rej = REJECTED_PER_ANCHOR * max(len(a), 1)
    i = 0
    while i < e_total:
        i = kern.run_events(
            i,
            ev_t,
            ev_kind,
            ev_tag,
            ev_other,
            ev_z,
            ev_sig,
            ev_h,
            a,
            x,
            p,
            t_state,
            t_acc,
            live,
            n_rej,
            amb,
            pend,
            pend_x,
            pend_p,
            pend_prior,
            cnt_used,
            cnt_gated,
            opts.q,
            gate,
            opts.huber_c,
            opts.max_gap,
            max_rej,
            two_d,
            opts.smooth,
            n_nodes,
            last_node,
            rec_tag,
            rec_prev,
            rec_t,
            rec_x,
            rec_p,
            ev_nis,
            ev_acc,
            out_node,
            out_x,
            out_p,
            out_used,
            out_status,
            chk_x,
            chk_p,
            chk_ok,
            chk_gate,
            CHECK_RUN,
            n_bad,
            starts,
        )
        if i >= e_total:
            break
        tag = int(ev_tag[i])
        found = fixer.first_fix(tag, float(ev_t[i]))
        if found is None:
            pend[tag] = e_total  # no usable fix for the rest of the run
        else:
            set_start(tag, *found)
            pend[tag] = max(int(pend[tag]), i)

    def estimates(xo: FloatArray, po: FloatArray, method: str) -> Estimates:
        pos = xo[:, :3].reshape(n_out, k, 3)
        vel = xo[:, 3:].reshape(n_out, k, 3)
        cov = po[:, :3, :3].reshape(n_out, k, 3, 3)
        return Estimates(
            key,
            out_t,
            ids,
            pos.copy(),
            cov.copy(),
            out_used.reshape(n_out, k).copy(),
            out_status.reshape(n_out, k).copy(),
            vel.copy(),
            None,
            method,
        )

    filtered = estimates(out_x, out_p, "ekf")
    smoothed = None
    if opts.smooth:
        xs_n, ps_n = kern.rts_nodes(int(n_nodes[0]), rec_prev, rec_t, rec_x, rec_p, opts.q, two_d)
        sx, spp = out_x.copy(), out_p.copy()
        have = out_node >= 0
        sx[have] = xs_n[out_node[have]]
        spp[have] = ps_n[out_node[have]]
        smoothed = estimates(sx, spp, "smoother")
    inv = np.empty(e_total, dtype=np.int64)
    inv[order] = np.arange(e_total)
    nis, acc = np.empty(r), np.empty(r, dtype=np.bool_)
    nis[srt] = ev_nis[inv[:r]]  # back to the caller's order
    acc[srt] = ev_acc[inv[:r]]
    return StreamTrack(filtered, smoothed, nis, acc, starts)
