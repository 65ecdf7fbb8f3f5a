"""Track a whole run in one call: :func:`track_stream`, the form the pipeline runs.

:class:`uwbswarm.tracking.stream.StreamTracker` is the tracker, fed chunk by chunk or at once. Given a
whole run, :func:`track_stream` also chooses each tag's process noise from the run itself (``q=None``:
:mod:`uwbswarm.tracking.process_noise`, one filter pass per candidate, sharing the windowed fixes), then
tracks at it and smooths (``smooth=True``). A live run has no whole run: :class:`OnlineProcessNoise` makes
the same choice over its latest ranges, again every so often, for a chunked tracker to take.
"""

from __future__ import annotations

import copy
import dataclasses
from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import BoolArray, FloatArray, IntArray
from uwbswarm.errors import ConfigError, GeometryError
from uwbswarm.estimate import Estimates
from uwbswarm.tracking.models import DEFAULT_Q
from uwbswarm.tracking.process_noise import Q_GRID, best_q, innovation_cost
from uwbswarm.tracking.stream import RangeStream, StreamOptions, StreamTracker
from uwbswarm.tracking.windowed import WindowedFixes

__all__ = ["Q_MAX_RANGES", "Q_REFRESH_S", "Q_WINDOW_S", "OnlineProcessNoise", "StreamTrack", "track_stream"]

#: Seconds of a live run's latest ranges that choose its tags' q, and how often the choice is made again:
#: 20 s of ranges at the usual 10-40 Hz per link put q within a factor of about 1.5 (the choice over a
#: whole run in ``tests/tracking/test_tracking_process_noise.py`` is within 1.3x over 60 s), and a UAV's
#: way of moving changes over tens of seconds, not faster. The first choice comes after REFRESH_S.
Q_WINDOW_S = 20.0
Q_REFRESH_S = 10.0
#: The most ranges of a tag one choice looks at (the latest): 12.5 s of 8 links at 40 Hz.
Q_MAX_RANGES = 4000
#: Output times of the choice's passes, s apart (the integrity checks that restart a track run at them).
_Q_OUTPUT_S = 0.5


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
    q : (K,) float64, m²/s³
        The process noise each tag was tracked with (given, or chosen from its innovations).
    q_scored : (K,) int64
        The ranges whose innovations chose each tag's q (0: q was given, or no range of the tag had a track
        under every candidate, and it is the default).
    """

    filtered: Estimates
    smoothed: Estimates | None
    nis: FloatArray
    accepted: npt.NDArray[np.bool_]
    starts: IntArray
    q: FloatArray
    q_scored: IntArray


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
    q_tags: npt.ArrayLike | None = None,
    q_candidates: npt.ArrayLike | None = None,
) -> StreamTrack:
    """Track K tags from time-stamped ranges and report them at ``out_times`` (one tracker call).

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
    q_tags : (K,) float or float, m²/s³, optional
        Each tag's process noise, over the options' ``q`` (a choice of an earlier call, ``StreamTrack.q``).
        Without it and with ``q=None`` each tag's is chosen from its innovations (:mod:`uwbswarm.tracking.
        process_noise`: one filter pass per candidate of ``Q_GRID`` first).
    q_candidates : (G,) or (G, K) float, m²/s³, optional
        The candidates of that choice instead of ``Q_GRID`` (per tag: each column even in log q).

    Returns
    -------
    StreamTrack
    """
    opts = StreamOptions() if options is None else options
    tag_of_range = np.asarray(stream.tag, dtype=np.int64)
    if len(tag_of_range) and (tag_of_range.min() < 0 or tag_of_range.max() >= n_tags):
        raise GeometryError(f"range stream: tag index outside 0..{n_tags - 1}")

    fresh = StreamTracker(
        anchors,
        dataclasses.replace(opts, q=DEFAULT_Q),
        n_tags=n_tags,
        height_per_range=stream.height is not None,
    )
    if x0 is not None:
        xs = np.asarray(x0, dtype=np.float64)
        if xs.shape != (n_tags, 3):
            raise GeometryError(f"x0 has shape {xs.shape}; expected ({n_tags}, 3)")
        s0 = np.broadcast_to(np.asarray(x0_sigma, dtype=np.float64), (n_tags,))
        t0s = np.broadcast_to(
            np.asarray(-np.inf if x0_time is None else x0_time, dtype=np.float64), (n_tags,)
        )
        for tag in np.flatnonzero(np.isfinite(xs).all(axis=1)).tolist():
            fresh.set_prior(tag, xs[tag], float(s0[tag]), float(t0s[tag]))
    shared: list[tuple[WindowedFixes, tuple[FloatArray, FloatArray, BoolArray, IntArray]]] = []

    def tracker_at(q: FloatArray, record: bool) -> StreamTracker:
        # A copy of the fresh tracker (its anchors' plane found once), with the windowed fixes of the first
        # pass: every pass sees the same ranges and outputs.
        tracker = copy.deepcopy(fresh)
        tracker.record = record
        tracker.q_tags[:] = q
        tracker.window_fixes = shared[0] if shared else None
        return tracker

    scored = np.zeros(n_tags, dtype=np.int64)
    if q_tags is not None:
        q = np.broadcast_to(np.asarray(q_tags, dtype=np.float64), (n_tags,)).copy()
        if not (np.isfinite(q).all() and (q >= 0).all()):
            raise ConfigError(f"q_tags (process noise, m²/s³) must be finite and >= 0; got {q.tolist()}")
    elif opts.q is not None:
        q = np.full(n_tags, opts.q)
    else:
        # One filter pass per candidate, the same ranges and outputs, then each tag's least cost.
        # An inter-tag range speaks for both of its tags.
        tag_of = [tag_of_range]
        if stream.inter_a is not None and stream.inter_b is not None:
            tag_of += [np.asarray(stream.inter_a, dtype=np.int64), np.asarray(stream.inter_b, dtype=np.int64)]
        grid = Q_GRID if q_candidates is None else np.asarray(q_candidates, dtype=np.float64)
        cands = np.broadcast_to(grid.reshape(len(grid), -1), (len(grid), n_tags))
        if not (np.isfinite(cands).all() and (cands > 0).all()):
            raise ConfigError(f"q_candidates (m²/s³) must be finite and > 0; got {grid.tolist()}")
        nis_all, s_all = [], []
        for cand in cands:
            trial = tracker_at(cand, False)
            _est, nis_g, _acc = trial.process(stream, out_times)
            if not shared and trial.window_fixes is not None:
                shared.append(trial.window_fixes)
            inter_nis, inter_s = trial.inter_innovations
            nis_all.append(np.concatenate([nis_g, inter_nis, inter_nis]))
            s_all.append(np.concatenate([trial.innovation_var, inter_s, inter_s]))
        cost, scored = innovation_cost(
            np.array(nis_all), np.array(s_all), np.concatenate(tag_of), n_tags, fresh.gate, opts.huber_c
        )
        q = best_q(cands, cost, scored, DEFAULT_Q)
    tracker = tracker_at(q, opts.smooth)
    filtered, nis, acc = tracker.process(stream, out_times)
    smoothed = tracker.smooth() if opts.smooth else None
    ids = np.arange(n_tags, dtype=np.int64) if tag_ids is None else np.asarray(tag_ids, dtype=np.int64)

    def relabel(e: Estimates) -> Estimates:
        return dataclasses.replace(e, key=key, tag_ids=ids)

    return StreamTrack(
        relabel(filtered),
        None if smoothed is None else relabel(smoothed),
        nis,
        acc,
        tracker.starts,
        q,
        scored,
    )


class OnlineProcessNoise:
    """Each tag's process noise as a live run goes: :func:`track_stream`'s choice over the tag's ranges of
    the last ``window_s`` seconds, made again for each tag every ``refresh_s`` seconds.

    Feed it the chunks a :class:`~uwbswarm.tracking.stream.StreamTracker` is fed (:meth:`add`); when a
    choice is made, :meth:`add` returns it for the tracker's ``q_tags``. Its cost stays small and even
    whatever the number of tags, because a live run must not stall on it:

    * one tag per choice, in turn, the choices spread over the refresh period (with 30 tags, one every
      third of a second);
    * at most :data:`Q_MAX_RANGES` of the tag's latest ranges (inter-tag ranges, which need the other
      tag's track, are left out);
    * the whole grid ``Q_GRID`` at a tag's first choice, then its q and the half-decades either side (the q
      walks half a decade per choice at most; three passes of at most 4,000 ranges take a few ms).

    Parameters
    ----------
    anchors : (M, 3) float, m
    options : StreamOptions
        The tracker's options (its ``q`` is not used).
    window_s, refresh_s : float, s
    """

    def __init__(
        self,
        anchors: npt.ArrayLike,
        options: StreamOptions,
        *,
        window_s: float = Q_WINDOW_S,
        refresh_s: float = Q_REFRESH_S,
    ) -> None:
        if not (window_s > 0 and refresh_s > 0):
            raise ConfigError(f"window_s and refresh_s must be > 0 s; got {window_s} and {refresh_s}")
        self.anchors = np.asarray(anchors, dtype=np.float64)
        self.opts = dataclasses.replace(options, q=None, smooth=False)
        self.window_s, self.refresh_s = float(window_s), float(refresh_s)
        # Each tag's ranges of the window, as pieces (t, anchor, range, height or None) of the chunks.
        self._pieces: dict[int, deque[tuple[FloatArray, IntArray, FloatArray, FloatArray | None]]] = {}
        self._t_first = np.inf
        self._t_fit = -np.inf
        self._fitted: dict[int, float] = {}  # each tag's time of its latest choice
        #: Each tag's q of the latest choice (NaN: none yet, or none of its ranges was scored).
        self.q: FloatArray = np.zeros(0)

    def add(self, chunk: RangeStream, t: float, n_tags: int, sigma: float) -> FloatArray | None:
        """Keep the chunk's anchor ranges (at or before ``t``, s); at a choice, return each of the ``n_tags``
        tags' q (NaN where none was chosen: keep what it has). ``sigma`` (m) is the range noise scale of
        now, which the choice gives every range of the window: a scale measured as the run goes starts from
        few residuals, and ranges fed at a scale read too small would call for a q to make up for it."""
        if len(self.q) < n_tags:
            self.q = np.concatenate([self.q, np.full(n_tags - len(self.q), np.nan)])
        self._t_first = min(self._t_first, t)
        tag = np.asarray(chunk.tag, dtype=np.int64)
        if len(tag):
            order = np.argsort(tag, kind="stable")
            cuts = np.flatnonzero(np.diff(tag[order])) + 1
            for rows in np.split(order, cuts):
                h = None if chunk.height is None else np.asarray(chunk.height)[rows]
                piece = (
                    np.asarray(chunk.t)[rows],
                    np.asarray(chunk.anchor)[rows],
                    np.asarray(chunk.range_m)[rows],
                    h,
                )
                self._pieces.setdefault(int(tag[rows[0]]), deque()).append(piece)
        start = t - self.window_s
        for k in list(self._pieces):
            pieces = self._pieces[k]
            while pieces and float(pieces[0][0].max()) < start:
                pieces.popleft()
            if not pieces:
                del self._pieces[k]
        if not self._pieces or t - self._t_first < self.refresh_s:
            return None
        if t - self._t_fit < self.refresh_s / len(self._pieces):
            return None
        k = min(self._pieces, key=lambda tag: self._fitted.get(tag, -np.inf))
        if t - self._fitted.get(k, -np.inf) < self.refresh_s:
            return None
        self._t_fit = self._fitted[k] = t
        stream = self._one_tag(k, sigma)
        out = np.arange(float(stream.t[0]) + _Q_OUTPUT_S, t + 1e-9, _Q_OUTPUT_S)
        # The whole grid first, then the tag's q and its neighbours half a decade off (kept inside the grid).
        step = 10.0**0.5
        now = self.q[k]
        centre = float(np.clip(now, Q_GRID[0] * step, Q_GRID[-1] / step))
        grid = Q_GRID if not np.isfinite(now) else centre * step ** np.array([-1.0, 0.0, 1.0])
        res = track_stream(self.anchors, stream, out, 1, self.opts, q_candidates=grid)
        if res.q_scored[0] > 0:
            self.q[k] = res.q[0]
        return self.q.copy()

    def _one_tag(self, k: int, sigma: float) -> RangeStream:
        """Tag k's latest Q_MAX_RANGES ranges of the window, as tag 0, every range at ``sigma``."""
        pieces = self._pieces[k]
        t = np.concatenate([p[0] for p in pieces])[-Q_MAX_RANGES:]
        anchor = np.concatenate([p[1] for p in pieces])[-Q_MAX_RANGES:].astype(np.int64)
        r = np.concatenate([p[2] for p in pieces])[-Q_MAX_RANGES:]
        heights = [p[3] for p in pieces]
        h: FloatArray | None = None
        if all(v is not None for v in heights):
            h = np.concatenate([v for v in heights if v is not None])[-Q_MAX_RANGES:]
        n = len(t)
        return RangeStream(t, np.zeros(n, dtype=np.int64), anchor, r, np.full(n, float(sigma)), h)
