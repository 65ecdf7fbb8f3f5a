"""Track a whole run in one call: :func:`track_stream`, the form the pipeline runs.

:class:`uwbswarm.tracking.stream.StreamTracker` is the tracker, fed chunk by chunk or at once. Given a
whole run, :func:`track_stream` also chooses each tag's process noise from the run itself (``q=None``:
:mod:`uwbswarm.tracking.process_noise`, one filter pass per candidate, sharing the windowed fixes), then
tracks at it and smooths (``smooth=True``).
"""

from __future__ import annotations

import copy
import dataclasses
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

__all__ = ["StreamTrack", "track_stream"]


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
    shared: list[tuple[WindowedFixes, tuple[FloatArray, FloatArray, BoolArray]]] = []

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
        nis_all, s_all = [], []
        for cand in Q_GRID:
            trial = tracker_at(np.full(n_tags, cand), False)
            _est, nis_g, _acc = trial.process(stream, out_times)
            if not shared and trial.window_fixes is not None:
                shared.append(trial.window_fixes)
            inter_nis, inter_s = trial.inter_innovations
            nis_all.append(np.concatenate([nis_g, inter_nis, inter_nis]))
            s_all.append(np.concatenate([trial.innovation_var, inter_s, inter_s]))
        cost, scored = innovation_cost(
            np.array(nis_all), np.array(s_all), np.concatenate(tag_of), n_tags, fresh.gate, opts.huber_c
        )
        q = best_q(Q_GRID, cost, scored, DEFAULT_Q)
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
