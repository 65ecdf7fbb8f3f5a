"""The per-range tracker of asynchronous ranges (uwbswarm.tracking.stream): one form against another,
consistency, starts and restarts, 2-D, cooperative ranges, the coplanar mirror, bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import numpy.typing as npt
import pytest

from uwbswarm.errors import ConfigError, GeometryError
from uwbswarm.estimate import Status
from uwbswarm.solvers import solve
from uwbswarm.solvers.mirror import anchor_plane
from uwbswarm.solvers.window import latest_in_window
from uwbswarm.tracking import rts_smooth, run_ekf
from uwbswarm.tracking.batch import track_stream
from uwbswarm.tracking.stream import RangeStream, StreamOptions, StreamTracker

ANCHORS = np.array(
    [[0, 0, 0.2], [12, 0, 2.5], [12, 10, 0.3], [0, 10, 2.8], [6, -1, 1.0], [6, 11, 3.0]], dtype=float
)
SIGMA_M = 0.1
SAME_M = 1e-8
FloatArray = npt.NDArray[np.float64]


def _truth(t: FloatArray, k: int = 0) -> FloatArray:
    return np.stack(
        [6 + 3 * np.cos(0.3 * t + k), 5 + 3 * np.sin(0.3 * t + k), 1.5 + 0.5 * np.sin(0.2 * t)], axis=-1
    )


def _async(
    rng: np.random.Generator,
    duration: float = 30.0,
    rate: float = 10.0,
    k: int = 1,
    anchors: FloatArray = ANCHORS,
) -> RangeStream:
    """Every link at its own jittered times, 10 % dropouts."""
    ts, tags, an, rr = [], [], [], []
    for tag in range(k):
        for m in range(len(anchors)):
            t = np.cumsum(rng.uniform(0.7, 1.3, int(duration * rate * 1.2)) / rate) + rng.uniform(0, 0.1)
            t = t[(t < duration) & (rng.random(len(t)) > 0.1)]
            d = np.linalg.norm(_truth(t, tag) - anchors[m], axis=1)
            ts.append(t)
            tags.append(np.full(len(t), tag))
            an.append(np.full(len(t), m))
            rr.append(d + rng.normal(0, SIGMA_M, len(t)))
    return RangeStream(np.concatenate(ts), np.concatenate(tags), np.concatenate(an), np.concatenate(rr))


def _with_inter(
    rng: np.random.Generator,
    full: RangeStream,
    keep: npt.NDArray[np.bool_],
    k: int,
    duration: float,
    rate_hz: float,
) -> RangeStream:
    """The kept anchor ranges of ``full`` plus ranges between every pair of the k tags at random times."""
    it, ia, ib, ir = [], [], [], []
    for a in range(k):
        for b in range(a + 1, k):
            t = np.sort(rng.uniform(0, duration, int(duration * rate_hz)))
            d = np.linalg.norm(_truth(t, a) - _truth(t, b), axis=1)
            it.append(t)
            ia.append(np.full(len(t), a))
            ib.append(np.full(len(t), b))
            ir.append(d + rng.normal(0, SIGMA_M, len(t)))
    return RangeStream(
        full.t[keep], full.tag[keep], full.anchor[keep], full.range_m[keep],
        inter_t=np.concatenate(it), inter_a=np.concatenate(ia), inter_b=np.concatenate(ib),
        inter_range_m=np.concatenate(ir),
    )  # fmt: skip


def _rmse(est: FloatArray, truth: FloatArray) -> float:
    e = np.linalg.norm(est - truth, axis=-1)
    return float(np.sqrt(np.nanmean(e**2)))


def test_equals_the_cluster_ekf_and_rts_on_snapshots() -> None:
    # The same ranges in the same order, the same start and no Huber weighting: the compiled per-range loop
    # and the reference cluster EKF (one UAV) and its RTS smoother agree to rounding.
    rng = np.random.default_rng(3)
    times = np.arange(40) * 0.1
    truth = _truth(times)
    r = np.linalg.norm(truth[:, None] - ANCHORS[None], axis=-1) + rng.normal(0, SIGMA_M, (40, len(ANCHORS)))
    r[rng.random(r.shape) < 0.2] = np.nan
    x0 = truth[0] + 0.3
    ref = run_ekf(ANCHORS, r[:, None], times, x0=x0[None], sigma=SIGMA_M, restart=False)
    smooth_ref = rts_smooth(ref)
    n, m = np.nonzero(np.isfinite(r))
    stream = RangeStream(times[n], np.zeros(len(n), np.int64), m, r[n, m])
    opts = StreamOptions(sigma=SIGMA_M, huber_c=0.0, smooth=True, max_gap=10.0)
    got = track_stream(ANCHORS, stream, times, 1, opts, x0=x0[None], x0_time=times[:1], x0_sigma=1.0)
    np.testing.assert_allclose(got.filtered.positions[:, 0], ref.x_filt[:, :3], atol=SAME_M)
    np.testing.assert_allclose(got.filtered.velocities[:, 0], ref.x_filt[:, 3:], atol=SAME_M)
    np.testing.assert_allclose(got.filtered.covariance[:, 0], ref.p_filt[:, :3, :3], atol=SAME_M)
    assert got.smoothed is not None
    np.testing.assert_allclose(got.smoothed.positions[:, 0], smooth_ref.positions[:, 0], atol=1e-7)
    np.testing.assert_allclose(got.smoothed.covariance[:, 0], smooth_ref.covariance[:, 0, :3, :3], atol=1e-7)


def test_asynchronous_ranges_are_tracked_and_smoothed() -> None:
    rng = np.random.default_rng(7)
    stream = _async(rng, k=2)
    out = np.arange(1.0, 29.0, 0.1)
    res = track_stream(ANCHORS, stream, out, 2, StreamOptions(smooth=True, max_age=0.15))
    truth = np.stack([_truth(out, 0), _truth(out, 1)], axis=1)
    assert res.smoothed is not None
    m = len(ANCHORS)
    snap = latest_in_window(stream.t, stream.tag * m + stream.anchor, stream.range_m, out, 2 * m, 0.15)
    window = _rmse(solve(ANCHORS, snap.reshape(len(out), 2, m)).positions, truth)
    ekf, rts = _rmse(res.filtered.positions, truth), _rmse(res.smoothed.positions, truth)
    assert ekf < 0.6 * window and rts < 0.6 * ekf, (window, ekf, rts)
    assert (res.filtered.status == Status.OK).mean() > 0.95
    assert res.starts.tolist() == [1, 1]
    # Consistency: the filter's NIS averages 1 per range, the NEES of the smoothed position about 3.
    assert 0.7 < np.nanmean(res.nis[res.accepted]) < 1.3
    err = res.smoothed.positions - truth
    nees = np.einsum("nki,nkij,nkj->nk", err, np.linalg.inv(res.smoothed.covariance), err)
    assert 2.0 < nees.mean() < 4.5
    eig = np.linalg.eigvalsh(res.filtered.covariance.reshape(-1, 3, 3))
    assert (eig > 0).all()


def test_gross_ranges_are_gated_and_a_gap_restarts_the_track() -> None:
    rng = np.random.default_rng(11)
    s = _async(rng, duration=30.0)
    keep = (s.t < 10.0) | (s.t > 15.0)  # a 5 s outage
    r = s.range_m.copy()
    bad = rng.random(len(r)) < 0.02
    r[bad] += 30.0
    stream = RangeStream(s.t[keep], s.tag[keep], s.anchor[keep], r[keep])
    out = np.arange(0.5, 29.5, 0.25)
    res = track_stream(ANCHORS, stream, out, 1, StreamOptions(max_age=0.15))
    assert not res.accepted[bad[keep]].any()
    assert res.starts[0] == 2
    st = res.filtered.status[:, 0]
    in_gap = (out > 12.5) & (out < 15.0)
    assert (st[in_gap] == Status.TOO_FEW_RANGES).all() and np.isnan(res.filtered.positions[in_gap]).all()
    assert ((st[(out > 10.1) & (out < 11.9)]) == Status.PREDICTED).all()
    later = out > 16.0
    assert (st[later] == Status.OK).mean() > 0.9
    assert _rmse(res.filtered.positions[later], _truth(out[later])[:, None]) < 0.2


def test_two_d_with_a_height_per_range() -> None:
    rng = np.random.default_rng(5)
    s = _async(rng, duration=20.0)
    h = _truth(s.t)[:, 2]
    stream = RangeStream(s.t, s.tag, s.anchor, s.range_m, height=h)
    out = np.arange(1.0, 19.0, 0.2)
    res = track_stream(ANCHORS, stream, out, 1, StreamOptions(smooth=True, max_age=0.15))
    assert res.smoothed is not None
    truth = _truth(out)
    np.testing.assert_allclose(res.smoothed.positions[:, 0, 2], truth[:, 2], atol=0.05)
    xy = np.linalg.norm(res.smoothed.positions[:, 0, :2] - truth[:, :2], axis=-1)
    assert np.sqrt(np.mean(xy**2)) < 0.1
    assert (res.smoothed.covariance[:, 0, 2, 2] < 1e-9).all()


def test_cooperative_tags_with_known_starts_and_too_few_anchors() -> None:
    # Three tags each hear only two anchors; ranges between the tags and known starts keep all tracked.
    rng = np.random.default_rng(2)
    k, duration = 3, 20.0
    full = _async(rng, duration=duration, k=k)
    sees = [(0, 1), (2, 3), (4, 5)]
    keep = np.array([a in sees[tag] for tag, a in zip(full.tag, full.anchor, strict=True)])
    stream = _with_inter(rng, full, keep, k, duration, rate_hz=8.0)
    x0 = np.stack([_truth(np.zeros(1), tag)[0] for tag in range(k)])
    out = np.arange(0.5, duration - 0.5, 0.2)
    res = track_stream(ANCHORS, stream, out, k, StreamOptions(smooth=True), x0=x0, x0_sigma=0.1)
    truth = np.stack([_truth(out, tag) for tag in range(k)], axis=1)
    assert res.smoothed is not None
    assert (res.filtered.status == Status.OK).mean() > 0.9
    assert _rmse(res.smoothed.positions, truth) < 0.3


def test_coplanar_anchors_flag_the_mirror_unless_a_side_is_given() -> None:
    flat = np.array([[0, 0, 0], [6, 0, 0], [6, 5, 0], [0, 5, 0]], dtype=float)
    rng = np.random.default_rng(4)
    s = _async(rng, duration=10.0, anchors=flat)
    out = np.arange(1.0, 9.0, 0.5)
    res = track_stream(flat, s, out, 1, StreamOptions(max_age=0.15))
    assert (res.filtered.status == Status.AMBIGUOUS).all()
    for side, sign in (("above", 1.0), ("below", -1.0)):
        got = track_stream(flat, s, out, 1, StreamOptions(max_age=0.15, side=side))
        assert (got.filtered.status == Status.OK).all()
        assert (sign * got.filtered.positions[:, 0, 2] > 0.5).all()
    _c, n = anchor_plane(flat) or (None, None)
    assert n is not None and n[2] == pytest.approx(1.0)
    assert anchor_plane(ANCHORS) is None


def test_bad_input_is_an_error() -> None:
    s = RangeStream(np.array([0.0, 1.0]), np.array([0, 0]), np.array([0, 9]), np.array([1.0, 1.0]))
    with pytest.raises(GeometryError, match="anchor index"):
        track_stream(ANCHORS, s, [0.5], 1)
    s = RangeStream(np.array([0.0, np.nan]), np.array([0, 0]), np.array([0, 1]), np.array([1.0, 1.0]))
    with pytest.raises(GeometryError, match="non-finite time"):
        track_stream(ANCHORS, s, [0.5], 1)
    with pytest.raises(ConfigError, match="max_age"):
        StreamOptions(max_age=0.0)
    with pytest.raises(ConfigError, match="side"):
        StreamOptions(side="left")
    with pytest.raises(GeometryError, match="x0"):
        track_stream(ANCHORS, _async(np.random.default_rng(0), 2.0), [0.5], 1, x0=np.zeros((2, 3)))


def test_fed_frame_by_frame_equals_one_call() -> None:
    # The live path feeds the tracker chunk by chunk; the offline path in one call. Same estimates.
    rng = np.random.default_rng(21)
    s = _async(rng, duration=12.0, k=2)
    r = s.range_m.copy()
    r[rng.random(len(r)) < 0.03] += 20.0  # gross ranges: gated in both
    s = RangeStream(s.t, s.tag, s.anchor, r)
    out = np.arange(0.2, 12.0, 0.2)
    opts = StreamOptions(max_age=0.15)
    whole = track_stream(ANCHORS, s, out, 2, opts).filtered
    tracker = StreamTracker(ANCHORS, opts, n_tags=2)
    rows = []
    for lo, hi in zip(np.concatenate([[-1.0], out[:-1]]), out, strict=True):
        sel = np.flatnonzero((s.t > lo) & (s.t <= hi))
        chunk = RangeStream(s.t[sel], s.tag[sel], s.anchor[sel], s.range_m[sel])
        est, _nis, _acc = tracker.process(chunk, [hi])
        rows.append(est)
    pos = np.concatenate([e.positions for e in rows])
    cov = np.concatenate([e.covariance for e in rows])
    np.testing.assert_allclose(pos, whole.positions, atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(cov, whole.covariance, atol=1e-9, equal_nan=True)
    np.testing.assert_array_equal(np.concatenate([e.status for e in rows]), whole.status)


def test_tags_with_too_few_anchors_start_from_their_tracked_neighbours() -> None:
    # Tag 0 hears all 6 anchors; tags 1 and 2 only three each, and range to the others: no x0 is given,
    # yet they start (from a fix on their anchors plus the live neighbours' tracks) and are tracked.
    rng = np.random.default_rng(12)
    k, duration = 3, 20.0
    full = _async(rng, duration=duration, k=k)
    keep = (full.tag == 0) | np.isin(full.anchor + 10 * full.tag, [10, 11, 12, 23, 24, 25])
    stream = _with_inter(rng, full, keep, k, duration, rate_hz=10.0)
    out = np.arange(0.5, duration - 0.5, 0.2)
    res = track_stream(ANCHORS, stream, out, k, StreamOptions(smooth=True, max_age=0.3))
    truth = np.stack([_truth(out, tag) for tag in range(k)], axis=1)
    assert res.smoothed is not None and (res.starts >= 1).all()
    late = out > 3.0
    assert (res.filtered.status[late] == Status.OK).mean() > 0.9
    assert _rmse(res.smoothed.positions[late], truth[late]) < 0.4


def test_an_anchor_surveyed_metres_off_leaves_no_track_ok_far_off() -> None:
    """A track that holds out the ranges it cannot fit would say OK metres off (every row OK, up to 2.1 m
    off, before): where the ranges disagree with the anchors the rows are INCONSISTENT, tracked or not."""
    from uwbswarm.tracking import _stream_kernel
    from uwbswarm.tracking.windowed import CONTRADICTED, MISFIT

    assert (_stream_kernel._CONTRADICTED, _stream_kernel._MISFIT) == (CONTRADICTED, MISFIT)
    rng = np.random.default_rng(5)
    stream = _async(rng, duration=20.0, k=2)
    wrong = ANCHORS.copy()
    wrong[2, 0] += 3.0
    out = np.arange(1.0, 19.5, 0.25)
    for smooth in (False, True):
        res = track_stream(wrong, stream, out, 2, StreamOptions(max_age=0.15, smooth=smooth))
        est = res.smoothed if smooth else res.filtered
        assert est is not None
        for k in range(2):
            ok = est.status[:, k] == Status.OK
            assert ok.mean() < 0.1
            assert (np.linalg.norm(est.positions[ok, k] - _truth(out[ok], k), axis=1) < 1.0).all()
            assert (est.status[:, k] == Status.INCONSISTENT).mean() > 0.9


def test_a_fast_tag_with_good_anchors_stays_ok() -> None:
    """A window's ranges are up to max_age apart, so a fast tag's windowed fix can fail its residual test from
    the motion alone: that is no reason for an INCONSISTENT row while the track gates nothing."""
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0.0, 30.0, 6 * 300))
    m = rng.integers(0, len(ANCHORS), len(t))
    truth = np.stack([6 + 3 * np.cos(t), 5 + 3 * np.sin(t), np.full(len(t), 1.5)], axis=-1)  # 3 m/s
    r = np.linalg.norm(truth - ANCHORS[m], axis=1) + rng.normal(0, SIGMA_M, len(t))
    out = np.arange(1.0, 29.0, 0.1)
    res = track_stream(
        ANCHORS, RangeStream(t, np.zeros(len(t), np.int64), m, r), out, 1, StreamOptions(max_age=0.2)
    )
    assert (res.filtered.status[:, 0] == Status.OK).mean() > 0.95


def test_inter_tag_ranges_are_weighted_by_their_own_deviation() -> None:
    # Tag-tag ranges 0.5 m long (biases no later floor adds to a track): at the noise sigma they pull both
    # tracks; given a deviation that holds them (inter_sigma) they barely move the tracks from what the
    # anchor ranges alone give, and the tracks keep their anchor-range accuracy.
    rng = np.random.default_rng(12)
    full = _async(rng, k=2)
    biased = _with_inter(rng, full, np.ones(len(full.t), dtype=bool), 2, 30.0, 10.0)
    assert biased.inter_range_m is not None
    biased = dataclasses.replace(biased, inter_range_m=biased.inter_range_m + 0.5)
    out = np.arange(1.0, 29.0, 0.1)
    truth = np.stack([_truth(out, 0), _truth(out, 1)], axis=1)
    alone = track_stream(ANCHORS, full, out, 2, StreamOptions(max_age=0.15)).filtered.positions
    trusted = track_stream(ANCHORS, biased, out, 2, StreamOptions(max_age=0.15)).filtered.positions
    weighed = track_stream(ANCHORS, biased, out, 2, StreamOptions(max_age=0.15, inter_sigma=0.5)).filtered
    assert _rmse(weighed.positions, truth) < 1.1 * _rmse(alone, truth) < _rmse(trusted, truth), (
        _rmse(alone, truth),
        _rmse(weighed.positions, truth),
        _rmse(trusted, truth),
    )
    with pytest.raises(ConfigError, match="inter_sigma must be positive"):
        StreamOptions(inter_sigma=0.0)
