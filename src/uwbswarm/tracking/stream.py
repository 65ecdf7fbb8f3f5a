"""Track tags from asynchronous, time-stamped ranges: every range updates its tag at its own time.

This is the tracker of the pipeline (``uwbswarm solve --track ekf|smoother``): ranges come as a list of
``(t, tag, anchor, range)`` in any rhythm (LinkTrack tags in NODE_FRAME2/3, ROS bags, public datasets), with
optional inter-tag ranges ``(t, node_a, node_b, range)``. Each tag has a constant-velocity EKF (state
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
at a known start position (``x0``); a tag that hears too few anchors but ranges to tags with tracks starts
from a fix on both (the neighbours' predicted positions as extra anchors, their variance added to the
ranges'), tried every ``max_age``. A track is dropped after ``max_gap`` seconds without an accepted range
or after ``max_rejected`` gated ranges in a row, and starts again the same way.

**Smoothing** (``smooth=True``) keeps every filtered state (one node per range and per output) and runs
Rauch-Tung-Striebel backwards along each tag's chain: time and memory linear in the number of ranges (about
360 bytes per range).

Statuses of the output rows (:class:`uwbswarm.estimate.Status`): OK (ranges accepted since the last
output), GATED (all of them gated), PREDICTED (none came), TOO_FEW_RANGES (no track yet), AMBIGUOUS (the
track started from a fix with a coplanar-anchor mirror and no ``side`` prior chose between the two),
INCONSISTENT (the track disagrees with the windowed fix there, or that fix's ranges disagree with the
anchors: :data:`~uwbswarm.tracking.windowed.CONTRADICTED`, with or without a track, or ``MISFIT`` while the
track gates ranges, as with an anchor surveyed metres off).

Defaults, from first principles: ``q = 1 m²/s³`` (:data:`~uwbswarm.tracking.models.DEFAULT_Q`, gentle flight),
or with ``q=None`` each tag's own from the innovation likelihood of its ranges
(:mod:`uwbswarm.tracking.process_noise`, one-call :func:`~uwbswarm.tracking.batch.track_stream`, as the
pipeline runs it); gate probability 0.999 (a correct range is rejected once in 1,000); Huber 1.345 sigmas
(95 % efficiency on Gaussian noise); ``max_gap`` 2 s (the CV prediction's position std grows as
``sqrt(q dt³/3)``: 1.6 m after 2 s, beyond which a fresh fix is the better start).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.special import chdtri  # the chi-square quantile, without importing scipy.stats

from uwbswarm.arrays import BoolArray, FloatArray, IntArray
from uwbswarm.errors import ConfigError, GeometryError
from uwbswarm.estimate import Estimates, Status
from uwbswarm.solvers import DEFAULT_SIGMA_M
from uwbswarm.solvers.mirror import Side, track_mirror
from uwbswarm.tracking import _stream_kernel as kern
from uwbswarm.tracking.ekf import DEFAULT_GATE_PROB, HUBER_C
from uwbswarm.tracking.models import DEFAULT_MAX_GAP_S, DEFAULT_Q
from uwbswarm.tracking.windowed import START_VELOCITY_SIGMA, WindowedFixes

__all__ = ["DEFAULT_MAX_GAP_S", "RangeStream", "StreamOptions", "StreamTracker"]


#: Gated ranges in a row, per anchor of the scene, after which a track counts as diverged.
REJECTED_PER_ANCHOR = 3
#: False-alarm probability of the integrity check of one output against its windowed fix (chi-square, 3 dof
#: or 2 in 2-D) and the disagreements in a row that restart the track from the fix.
CHECK_FALSE_ALARM = 1e-4
CHECK_RUN = 3


@dataclass(frozen=True, slots=True)
class RangeStream:
    """Time-stamped ranges of K tags, in any order (sorted by :func:`~uwbswarm.tracking.batch.track_stream`).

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
    """Options of :func:`~uwbswarm.tracking.batch.track_stream` (defaults in the module docstring).

    Attributes
    ----------
    sigma : float, m
        Range standard deviation where the stream gives none (the windowed fixes that start and check the
        tracks use the median of the stream's where it gives them; the mirror test of the anchors, this).
    q : float or None, m²/s³
        Acceleration PSD of the CV model; None: each tag's from its innovations
        (:mod:`uwbswarm.tracking.process_noise`; one-call :func:`~uwbswarm.tracking.batch.track_stream` only).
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
    inter_sigma : float or None, m
        Standard deviation of an inter-tag range; None: ``sigma``. A tag-tag range carries its two radios'
        steady biases, which no later floor adds to a track's covariance, so a caller that knows their
        deviations gives them here (the pipeline: noise, per-link and the pair's mean common bias).
    """

    sigma: float = DEFAULT_SIGMA_M
    q: float | None = DEFAULT_Q
    gate_prob: float = DEFAULT_GATE_PROB
    huber_c: float = HUBER_C
    max_gap: float = DEFAULT_MAX_GAP_S
    max_age: float = 0.2
    height: float | None = None
    side: str | None = None
    smooth: bool = False
    inter_sigma: float | None = None

    def __post_init__(self) -> None:
        for name in ("sigma", "max_gap", "max_age", "inter_sigma"):
            value = getattr(self, name)
            if name == "inter_sigma" and value is None:
                continue
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"tracker option {name} must be positive; got {value}")
        if self.q is not None and not (np.isfinite(self.q) and self.q >= 0):
            raise ConfigError(f"tracker option q (process noise, m²/s³) must be >= 0; got {self.q}")
        if not 0.0 < self.gate_prob < 1.0:
            raise ConfigError(f"tracker option gate_prob must be in (0, 1); got {self.gate_prob}")
        if self.side is not None:
            object.__setattr__(self, "side", Side.parse(self.side))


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


def _take(s: RangeStream, rows: IntArray) -> RangeStream:
    """The anchor ranges ``rows`` of a stream (in that order), its inter-tag ranges as they are."""

    def take(v: FloatArray | None) -> FloatArray | None:
        return None if v is None else np.asarray(v, dtype=np.float64)[rows]

    return dataclasses.replace(
        s,
        t=np.asarray(s.t, dtype=np.float64)[rows],
        tag=np.asarray(s.tag, dtype=np.int64)[rows],
        anchor=np.asarray(s.anchor, dtype=np.int64)[rows],
        range_m=np.asarray(s.range_m, dtype=np.float64)[rows],
        sigma=take(s.sigma),
        height=take(s.height),
    )


class StreamTracker:
    """The per-range tracker, fed chunk by chunk (a live stream) or in one call (a whole run).

    The state of every tag (its filter, its track's start and restart bookkeeping, the ranges of the last
    ``max_age`` seconds for windowed fixes) persists between calls to :meth:`process`, so feeding a run frame
    by frame gives the same estimates as feeding it at once, provided each chunk's ranges are not older
    than the previous chunk's outputs. :func:`~uwbswarm.tracking.batch.track_stream` is the one-call form.

    Parameters
    ----------
    anchors : (M, 3) float, m
    options : StreamOptions, optional
    n_tags : int
        Tags known at the start (more are added by :meth:`ensure_tags`).
    height_per_range : bool
        2-D tracking with a known height given with each range (``RangeStream.height``).
    record : bool
        Keep every filtered state for :meth:`smooth` (one call of :meth:`process` only).

    Attributes
    ----------
    q_tags : (K,) float, m²/s³
        Each tag's process noise (the options' ``q`` until set).
    innovation_var : (R,) float, m²
        The innovation variance S of each range of the last :meth:`process` call (NaN where the tag had no
        track), in the chunk's order: with the NIS, the innovation likelihood.
    inter_innovations : ((L,) float, (L,) float)
        NIS and S of each inter-tag range of the last call, in the chunk's order.
    window_fixes : (WindowedFixes, (chk_x, chk_p, chk_ok, chk_bad)) or None
        The windowed fixes of the last :meth:`process` call and its output checks (a call builds them unless
        they are set before the tracker's first call). They depend on the ranges, the outputs and the options
        but not on q: a fresh tracker of the same ranges, outputs and options at another q may be given
        them, unchecked (:func:`uwbswarm.tracking.batch.track_stream` does).
    """

    def __init__(
        self,
        anchors: npt.ArrayLike,
        options: StreamOptions | None = None,
        *,
        n_tags: int = 0,
        height_per_range: bool = False,
        record: bool = False,
    ) -> None:
        self.anchors = np.asarray(anchors, dtype=np.float64)
        if self.anchors.ndim != 2 or self.anchors.shape[1] != 3 or len(self.anchors) == 0:
            raise GeometryError(f"anchors have shape {self.anchors.shape}; expected (M, 3)")
        self.opts = StreamOptions() if options is None else options
        if self.opts.q is None:
            raise ConfigError(
                "the tracker needs a process noise q; q = None (from the innovations) is for one-call "
                "track_stream"
            )
        self.two_d = self.opts.height is not None or height_per_range
        self.record = record
        self.k = 0
        self.x: FloatArray = np.zeros((0, 6))
        self.p: FloatArray = np.zeros((0, 6, 6))
        self.t_state: FloatArray = np.zeros(0)
        self.t_acc: FloatArray = np.zeros(0)
        self.live: BoolArray = np.zeros(0, dtype=np.bool_)
        self.n_rej: IntArray = np.zeros(0, dtype=np.int64)
        self.n_bad: IntArray = np.zeros(0, dtype=np.int64)
        self.amb: BoolArray = np.zeros(0, dtype=np.bool_)
        self.starts: IntArray = np.zeros(0, dtype=np.int64)
        self.q_tags: FloatArray = np.zeros(0)
        self.innovation_var: FloatArray = np.zeros(0)
        self.inter_innovations: tuple[FloatArray, FloatArray] = (np.zeros(0), np.zeros(0))
        self.cnt_used: IntArray = np.zeros(0, dtype=np.int64)
        self.cnt_gated: IntArray = np.zeros(0, dtype=np.int64)
        self.prior_x: FloatArray = np.full((0, 3), np.nan)  # known start positions (x0) not used yet
        self.prior_var: FloatArray = np.zeros(0)
        self.prior_t: FloatArray = np.zeros(0)
        self.gate = float(chdtri(1, 1.0 - self.opts.gate_prob))
        self.chk_gate = float(chdtri(2 if self.two_d else 3, CHECK_FALSE_ALARM))
        self.max_rej = REJECTED_PER_ANCHOR * len(self.anchors)
        # The side prior of coplanar anchors, kept by the filter too (see _stream_kernel._keep_side); anchors
        # that are only flat for these radios (on tripods) have a mirror all the same (track_mirror).
        # Found once: the windowed fixes of every process call apply it too.
        self.plane = np.zeros(7)
        self.mirror = track_mirror(self.anchors, self.opts.sigma, self.opts.side)
        if self.mirror is not None and self.mirror.side is not None and not self.two_d:
            sign = 1.0 if self.mirror.side == "above" else -1.0
            self.plane = np.concatenate([self.mirror.point, self.mirror.normal, [sign]])
        self._history = RangeStream(np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
        self._inter_history = (np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
        self.next_try: FloatArray = np.zeros(0)  # time of each tag's next cooperative start try
        self._calls = 0
        self.window_fixes: tuple[WindowedFixes, tuple[FloatArray, FloatArray, BoolArray, IntArray]] | None = (
            None
        )
        self._nodes: tuple[int, IntArray, IntArray, FloatArray, FloatArray, IntArray] | None = None
        self._rec_p: FloatArray = np.zeros((0, 6, 6))
        self._out: tuple[FloatArray, FloatArray, IntArray, IntArray, FloatArray, int] | None = None
        self.ensure_tags(n_tags)

    def ensure_tags(self, n: int) -> None:
        """Make room for tags 0 .. n-1 (new tags have no track)."""
        grow = n - self.k
        if grow <= 0:
            return

        def pad(v: npt.NDArray[Any], fill: float, shape: tuple[int, ...] = ()) -> npt.NDArray[Any]:
            return np.concatenate([v, np.full((grow, *shape), fill, dtype=v.dtype)])

        self.x, self.p = pad(self.x, 0.0, (6,)), pad(self.p, 0.0, (6, 6))
        self.t_state, self.t_acc = pad(self.t_state, 0.0), pad(self.t_acc, 0.0)
        self.live, self.amb = pad(self.live, False), pad(self.amb, False)
        self.n_rej, self.n_bad, self.starts = pad(self.n_rej, 0), pad(self.n_bad, 0), pad(self.starts, 0)
        self.cnt_used, self.cnt_gated = pad(self.cnt_used, 0), pad(self.cnt_gated, 0)
        self.prior_x, self.prior_var = pad(self.prior_x, np.nan, (3,)), pad(self.prior_var, 1.0)
        self.prior_t = pad(self.prior_t, -np.inf)
        self.next_try = pad(self.next_try, -np.inf)
        assert self.opts.q is not None  # checked in __init__
        self.q_tags = pad(self.q_tags, self.opts.q)
        self.k = n

    def set_prior(self, tag: int, position: npt.ArrayLike, sigma: float = 1.0, t0: float = -np.inf) -> None:
        """A known start of ``tag``: it starts at its first range at or after ``t0`` (s) from ``position`` (m)
        with standard deviation ``sigma`` (m), instead of from a windowed fix."""
        self.ensure_tags(tag + 1)
        self.prior_x[tag] = np.asarray(position, dtype=np.float64)
        self.prior_var[tag] = float(sigma) ** 2
        self.prior_t[tag] = t0

    def process(
        self, stream: RangeStream, out_times: npt.ArrayLike
    ) -> tuple[Estimates, FloatArray, BoolArray]:
        """Feed a chunk of ranges and report every tag at ``out_times``.

        Returns
        -------
        estimates : Estimates
            Key ``t``, tags ``0 .. K-1`` (K after the chunk), the filter at each output time.
        nis : (R,) float64
            NIS of each range of the chunk (NaN where the tag had no track), in the chunk's order.
        accepted : (R,) bool
        """
        if self.record and self._calls:
            raise ConfigError("a recording tracker (for smoothing) takes one call of process")
        if self._calls:
            self.window_fixes = None  # a new chunk: new windows (only one-call trackers share theirs)
        self._calls += 1
        a, opts = self.anchors, self.opts
        n_in = (
            int(
                max(
                    stream.tag.max(initial=-1),
                    -1 if stream.inter_a is None else stream.inter_a.max(initial=-1),
                    -1 if stream.inter_b is None else stream.inter_b.max(initial=-1),
                )
            )
            + 1
        )
        self.ensure_tags(n_in)
        k = self.k
        _check(a, stream, k)
        srt = np.argsort(stream.t, kind="stable")
        stream = _take(stream, srt)
        out_t = np.sort(np.asarray(out_times, dtype=np.float64))
        n_out, r = len(out_t), len(stream.t)
        sig = np.full(r, opts.sigma) if stream.sigma is None else np.asarray(stream.sigma, dtype=np.float64)
        if not self.two_d:
            hgt = np.zeros(r)
        elif stream.height is not None:
            hgt = np.asarray(stream.height, dtype=np.float64)
        else:
            hgt = np.full(r, opts.height)
        n_inter = 0 if stream.inter_t is None else len(stream.inter_t)
        # One event list: anchor ranges, inter-tag ranges, then one output per (time, tag).
        none = np.zeros(0)
        ev_t = np.concatenate([stream.t, none if n_inter == 0 else stream.inter_t, np.repeat(out_t, k)])
        kinds = [
            np.full(r, kern.EV_ANCHOR),
            np.full(n_inter, kern.EV_INTER),
            np.full(n_out * k, kern.EV_OUTPUT),
        ]
        ev_kind = np.concatenate(kinds).astype(np.int64)
        ev_tag = np.concatenate(
            [stream.tag, none if n_inter == 0 else stream.inter_a, np.tile(np.arange(k), n_out)]
        )
        ev_other = np.concatenate(
            [stream.anchor, none if n_inter == 0 else stream.inter_b, np.arange(n_out * k)]
        )
        ev_z = np.concatenate(
            [stream.range_m, none if n_inter == 0 else stream.inter_range_m, np.zeros(n_out * k)]
        )
        inter_sig = opts.sigma if opts.inter_sigma is None else opts.inter_sigma
        ev_sig = np.concatenate([sig, np.full(n_inter, inter_sig), np.zeros(n_out * k)])
        ev_h = np.concatenate([hgt, np.full(n_inter, np.nan), np.full(n_out * k, np.nan)])
        order = np.lexsort((ev_kind == kern.EV_OUTPUT, ev_t))  # by time; at equal times ranges first
        ev_t, ev_z, ev_sig, ev_h = (
            np.ascontiguousarray(v[order], dtype=np.float64) for v in (ev_t, ev_z, ev_sig, ev_h)
        )
        ev_kind, ev_tag, ev_other = (
            np.ascontiguousarray(v[order], dtype=np.int64) for v in (ev_kind, ev_tag, ev_other)
        )
        e_total = len(order)

        pend = np.full(k, -1, dtype=np.int64)
        pend_x = np.zeros((k, 6))
        pend_p = np.zeros((k, 6, 6))
        pend_prior = np.zeros(k, dtype=np.bool_)
        # One node per event, two per inter-tag range, one more per prior start that keeps its event.
        n_rec = (e_total + n_inter + k) if self.record else 1
        n_nodes = np.zeros(1, dtype=np.int64)
        last_node = np.full(k, -1, dtype=np.int64)
        rec_tag = np.zeros(n_rec, dtype=np.int64)
        rec_prev = np.full(n_rec, -1, dtype=np.int64)
        rec_t = np.zeros(n_rec)
        rec_x = np.zeros((n_rec, 6))
        rec_p = np.zeros((n_rec, 6, 6))
        ev_nis = np.full(e_total, np.nan)
        ev_s = np.full(e_total, np.nan)
        ev_acc = np.zeros(e_total, dtype=np.bool_)
        out_node = np.full(n_out * k, -1, dtype=np.int64)
        out_x = np.full((n_out * k, 6), np.nan)
        out_p = np.full((n_out * k, 6, 6), np.nan)
        out_used = np.zeros(n_out * k, dtype=np.int64)
        out_status = np.full(n_out * k, int(Status.TOO_FEW_RANGES), dtype=np.int64)

        def pend_at(
            tag: int, t0: float, pos: FloatArray, cov: FloatArray, ambiguous: bool, prior: bool
        ) -> None:
            first = int(np.searchsorted(ev_t, t0, side="left"))
            mine = np.flatnonzero(ev_tag[first:] == tag)
            pend[tag] = first + int(mine[0]) if len(mine) else e_total
            pend_x[tag] = np.concatenate([pos, np.zeros(3)])
            pend_p[tag] = np.zeros((6, 6))
            pend_p[tag][:3, :3] = 0.5 * (cov + cov.T)
            pend_p[tag][3:, 3:] = START_VELOCITY_SIGMA**2 * np.eye(3)
            self.amb[tag] = ambiguous
            pend_prior[tag] = prior
            if pend[tag] < e_total:
                self.starts[tag] += 1

        for tag in np.flatnonzero(np.isfinite(self.prior_x).all(axis=1) & ~self.live).tolist():
            pend_at(tag, self.prior_t[tag], self.prior_x[tag], self.prior_var[tag] * np.eye(3), False, True)

        window = _concat(self._history, stream)
        inter_window = self._inter_history
        if n_inter:
            assert stream.inter_t is not None and stream.inter_a is not None and stream.inter_b is not None
            assert stream.inter_range_m is not None  # set together with the other inter fields
            chunk = (stream.inter_t, stream.inter_a, stream.inter_b, stream.inter_range_m)
            inter_window = tuple(np.concatenate([u, v]) for u, v in zip(inter_window, chunk, strict=True))  # type: ignore[assignment]
        if self.window_fixes is None:
            fixer = WindowedFixes(
                a, window, opts, k, inter_window if len(inter_window[0]) else None, self.mirror
            )
            self.window_fixes = (fixer, fixer.checks(out_t, k))
        fixer, (chk_x, chk_p, chk_ok, chk_bad) = self.window_fixes
        retry = np.full(k, -1, dtype=np.int64)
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
                self.x,
                self.p,
                self.t_state,
                self.t_acc,
                self.live,
                self.n_rej,
                self.amb,
                pend,
                pend_x,
                pend_p,
                pend_prior,
                retry,
                self.plane,
                self.cnt_used,
                self.cnt_gated,
                self.q_tags,
                self.gate,
                opts.huber_c,
                opts.max_gap,
                self.max_rej,
                self.two_d,
                self.record,
                n_nodes,
                last_node,
                rec_tag,
                rec_prev,
                rec_t,
                rec_x,
                rec_p,
                ev_nis,
                ev_s,
                ev_acc,
                out_node,
                out_x,
                out_p,
                out_used,
                out_status,
                chk_x,
                chk_p,
                chk_ok,
                chk_bad,
                self.chk_gate,
                CHECK_RUN,
                self.n_bad,
                self.starts,
            )
            if i >= e_total:
                break
            tag, t_i = int(ev_tag[i]), float(ev_t[i])
            if pend[tag] < i:  # a request, not a retry: the first anchor fix of the chunk from here
                found = fixer.first_fix(tag, t_i)
                if found is None:
                    pend[tag] = e_total  # no anchor fix in this chunk
                else:
                    pend_at(tag, *found, False)
                    pend[tag] = max(int(pend[tag]), i)
            if pend[tag] > i and fixer.inter is not None and t_i >= self.next_try[tag]:
                # Until then, the tag may start from its ranges to anchors and to tags that have tracks.
                coop = fixer.cooperative_fix(tag, t_i, self.x, self.p, self.t_state, self.live)
                if coop is not None:
                    pend_at(tag, t_i, coop[0], coop[1], False, False)
                    pend[tag] = i
                    continue
                self.next_try[tag] = t_i + opts.max_age
            if pend[tag] > i and fixer.inter is not None:
                later = int(np.searchsorted(ev_t, self.next_try[tag], side="left"))
                mine = np.flatnonzero(ev_tag[later:] == tag)
                nxt = later + int(mine[0]) if len(mine) else e_total
                retry[tag] = nxt if nxt < pend[tag] else -1
        # Prior starts that were used are spent; a later loss of the track restarts from a windowed fix.
        self.prior_x[self.live] = np.nan
        if len(stream.t):
            keep = window.t > float(window.t[-1]) - 2.0 * opts.max_age
            self._history = _take(window, np.flatnonzero(keep))
        if len(inter_window[0]):
            keep_i = inter_window[0] > float(np.max(inter_window[0])) - 2.0 * opts.max_age
            self._inter_history = tuple(v[keep_i] for v in inter_window)  # type: ignore[assignment]
        if self.record:
            self._nodes = (int(n_nodes[0]), rec_tag, rec_prev, rec_t, rec_x, out_node)
            self._rec_p = rec_p
        self._out = (out_x, out_p, out_used, out_status, out_t, n_out)
        inv = np.empty(e_total, dtype=np.int64)
        inv[order] = np.arange(e_total)
        nis, acc = np.empty(r), np.empty(r, dtype=np.bool_)
        nis[srt] = ev_nis[inv[:r]]  # back to the caller's order
        acc[srt] = ev_acc[inv[:r]]
        self.innovation_var = np.empty(r)
        self.innovation_var[srt] = ev_s[inv[:r]]
        self.inter_innovations = (ev_nis[inv[r : r + n_inter]], ev_s[inv[r : r + n_inter]])
        return self._estimates(out_x, out_p, "ekf"), nis, acc

    def _estimates(self, xo: FloatArray, po: FloatArray, method: str) -> Estimates:
        if self._out is None:
            raise ConfigError("no outputs yet: call process first")
        _ox, _op, used, status, out_t, n_out = self._out
        k = self.k
        return Estimates(
            "t",
            out_t,
            np.arange(k, dtype=np.int64),
            xo[:, :3].reshape(n_out, k, 3).copy(),
            po[:, :3, :3].reshape(n_out, k, 3, 3).copy(),
            used.reshape(n_out, k).copy(),
            status.reshape(n_out, k).copy(),
            xo[:, 3:].reshape(n_out, k, 3).copy(),
            None,
            method,
        )

    def smooth(self) -> Estimates:
        """The RTS smoother at the output times of the one :meth:`process` call (``record=True``)."""
        if self._nodes is None:
            raise ConfigError("smooth() needs a tracker made with record=True and one call of process")
        n_nodes, rec_tag, rec_prev, rec_t, rec_x, out_node = self._nodes
        xs_n, ps_n = kern.rts_nodes(
            n_nodes, rec_tag, rec_prev, rec_t, rec_x, self._rec_p, self.q_tags, self.two_d
        )
        assert self._out is not None  # set by the process call that recorded the nodes
        out_x, out_p = self._out[0].copy(), self._out[1].copy()
        have = out_node >= 0
        out_x[have] = xs_n[out_node[have]]
        out_p[have] = ps_n[out_node[have]]
        return self._estimates(out_x, out_p, "smoother")


def _concat(a: RangeStream, b: RangeStream) -> RangeStream:
    """Anchor ranges of two streams, one after the other (the windows' history; inter ranges left out)."""

    def cat(u: FloatArray | None, v: FloatArray | None, n: int, m: int) -> FloatArray | None:
        if u is None and v is None:
            return None
        return np.concatenate(
            [np.full(n, np.nan) if u is None else u, np.full(m, np.nan) if v is None else v]
        )

    n, m = len(a.t), len(b.t)
    return RangeStream(
        np.concatenate([a.t, b.t]),
        np.concatenate([a.tag, b.tag]).astype(np.int64),
        np.concatenate([a.anchor, b.anchor]).astype(np.int64),
        np.concatenate([a.range_m, b.range_m]),
        cat(a.sigma, b.sigma, n, m),
        cat(a.height, b.height, n, m),  # type: ignore[arg-type]
    )
