"""Ranging-delay self-calibration of the smoother: one delay per node from the ranges of known geometry.

Known geometry: anchor-anchor ranges, and ranges to tags at rest at their stated start positions (``x0``).
Fitting delays to residuals against a track estimated from the same biased ranges would let the track absorb
them (the two trade off along the network's scale), so only these ranges are used; without any the ranges
stay as they are (see :mod:`uwbswarm.ranging.delays` for the fit).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from uwbswarm.arrays import FloatArray, IntArray
from uwbswarm.estimate import Estimates
from uwbswarm.pipeline.inputs import RangeGroup
from uwbswarm.pipeline.options import CalibrationMode, SolveOptions, TrackMode

if TYPE_CHECKING:
    from uwbswarm.tracking.stream import RangeStream

__all__ = ["MIN_CALIBRATION_RANGES", "REST_RADIUS_M", "calibrate_delays", "calibrates", "positions_at"]

#: Distance (m) from where its track began within which a tag with a stated start counts as still at rest
#: there: three times the position noise of 0.1 m ranges.
REST_RADIUS_M = 0.3
#: Ranges of known geometry below which no delay is calibrated.
MIN_CALIBRATION_RANGES = 20


def calibrates(opts: SolveOptions) -> bool:
    """Whether to self-calibrate node delays (asked for, or auto: the smoother does)."""
    return opts.calibrate is not CalibrationMode.NONE and opts.track is TrackMode.SMOOTHER


def known_positions(est: Estimates, t: FloatArray, tag: IntArray, starts: FloatArray | None) -> FloatArray:
    """(R, 3) positions of tags at times ``t`` where they are known: at their stated start (``x0``) while
    the first smoothed track stays within REST_RADIUS_M of where it began (velocities are too noisy at a
    few ranges per second to tell rest from motion); NaN elsewhere."""
    out = np.full((len(t), 3), np.nan)
    if starts is None:
        return out
    for k in range(len(est.tag_ids)):
        if not np.isfinite(starts[k]).all():
            continue
        p = est.positions[:, k]
        have = np.asarray(np.isfinite(p).all(axis=1), dtype=bool)
        if not have.any():
            continue
        first = int(np.flatnonzero(have)[0])
        away = np.linalg.norm(p[first:] - p[first], axis=1)
        moving = np.flatnonzero(~have[first:] | (away > REST_RADIUS_M))
        end = est.times[first + int(moving[0])] if len(moving) else np.inf
        out[(tag == k) & (t < end)] = starts[k]
    return out


def calibrate_delays(
    g: RangeGroup,
    block_anchors: FloatArray,
    stream: RangeStream,
    est: Estimates,
    run: Callable[[RangeStream], Estimates],
    starts: FloatArray | None,
    sigma: float,
    notes: list[str],
) -> Estimates:
    """Node delays (:mod:`uwbswarm.ranging.delays`) from the ranges whose geometry is known, then the
    smoother again on corrected ranges.

    Known geometry: anchor-anchor ranges, and ranges to tags at rest at their stated start positions
    (``x0``). Fitting delays to residuals against a track estimated from the same biased ranges would let
    the track absorb them (the two trade off along the network's scale), so only these ranges are used;
    without any the ranges stay as they are.
    """
    from uwbswarm.ranging.delays import fit_node_delays

    mc, k = len(block_anchors), len(est.tag_ids)
    node_a, node_b, resid = [], [], []
    if len(g.pair_r):
        node_a.append(g.pair_a)
        node_b.append(g.pair_b)
        resid.append(g.pair_r - np.linalg.norm(block_anchors[g.pair_a] - block_anchors[g.pair_b], axis=-1))
    at = known_positions(est, stream.t, stream.tag, starts)
    node_a.append(mc + stream.tag)
    node_b.append(stream.anchor)
    resid.append(stream.range_m - np.linalg.norm(at - block_anchors[stream.anchor], axis=-1))
    inter = None
    if stream.inter_t is not None and stream.inter_a is not None and stream.inter_b is not None:
        assert stream.inter_range_m is not None  # set together with the other inter fields
        inter = (stream.inter_a, stream.inter_b, stream.inter_range_m)
        pa = known_positions(est, stream.inter_t, stream.inter_a, starts)
        pb = known_positions(est, stream.inter_t, stream.inter_b, starts)
        node_a.append(mc + stream.inter_a)
        node_b.append(mc + stream.inter_b)
        resid.append(stream.inter_range_m - np.linalg.norm(pa - pb, axis=-1))
    e = np.concatenate(resid)
    if np.isfinite(e).sum() < MIN_CALIBRATION_RANGES:
        return est
    fit = fit_node_delays(np.concatenate(node_a), np.concatenate(node_b), e, mc + k, sigma=sigma)
    d = fit.delays.copy()
    # A node no range of known geometry reaches (a tag without a stated start) is not measured: with radios
    # alike its delay is the measured ones' mean, not 0 (TIERS case 4: anchors +0.15 to +0.28 m, and the
    # tags' +0.38 m links were solved as if their own delays were 0).
    ranged = np.zeros(mc + k, bool)
    finite = np.isfinite(e)
    ranged[np.concatenate(node_a)[finite]] = True
    ranged[np.concatenate(node_b)[finite]] = True
    guessed = ~ranged
    if guessed.any() and ranged.any():
        d[guessed] = float(np.mean(d[ranged]))
    corrected = dataclasses.replace(stream, range_m=stream.range_m - d[mc + stream.tag] - d[stream.anchor])
    if inter is not None:
        ia, ib, ir = inter
        corrected = dataclasses.replace(corrected, inter_range_m=ir - d[mc + ia] - d[mc + ib])
    anchors_text = ", ".join(f"{v:+.2f}" for v in d[:mc])
    tags_text = ", ".join(f"{v:+.2f}" for v in d[mc:])
    if guessed[mc:].any():
        tags_text += " (" + ("those" if guessed[mc:].all() else "some") + " not measured: the measured mean)"
    notes.append(
        f"node delays calibrated on {int(np.isfinite(e).sum())} ranges of known geometry (m): anchors "
        f"{anchors_text}; tags {tags_text}"
    )
    return run(corrected)


def positions_at(est: Estimates, t: FloatArray, tag: IntArray) -> FloatArray:
    """Estimated positions (R, 3) of tags ``tag`` at times ``t``, linear between output rows (NaN outside)."""
    out = np.full((len(t), 3), np.nan)
    for k in range(len(est.tag_ids)):
        sel = tag == k
        p = est.positions[:, k]
        ok = np.isfinite(p).all(axis=1)
        if ok.sum() < 2 or not sel.any():
            continue
        tt = est.times[ok]
        inside = sel & (t >= tt[0]) & (t <= tt[-1])
        for axis in range(3):
            out[inside, axis] = np.interp(t[inside], tt, p[ok, axis])
    return out
