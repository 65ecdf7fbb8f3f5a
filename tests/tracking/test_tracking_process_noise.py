"""Each tag's process noise from its innovations (``q=None``): the q of the motion, not of its outliers."""

from __future__ import annotations

import numpy as np
import pytest
from tracking_scenes import BOX, cv_truth

from uwbswarm.errors import ConfigError, GeometryError
from uwbswarm.tracking.batch import Q_REFRESH_S, OnlineProcessNoise, track_stream
from uwbswarm.tracking.process_noise import Q_GRID, best_q, innovation_cost
from uwbswarm.tracking.stream import RangeStream, StreamOptions, StreamTracker

SIGMA_M = 0.1
DT_S = 0.02  # one range every 20 ms, round-robin over the 8 anchors


def _flight(
    rng: np.random.Generator, q_of_tag: list[float], seconds: float = 60.0
) -> tuple[RangeStream, int]:
    """Tags drawn from the CV model at their own q, one range at a time to each anchor in turn."""
    n = int(seconds / DT_S)
    t = np.arange(n) * DT_S
    ts, tags, anchors, ranges = [], [], [], []
    for k, q in enumerate(q_of_tag):
        states = cv_truth(rng, n, DT_S, q, np.array([10.0, 10.0, 3.0, 0.0, 0.0, 0.0]))
        m = (np.arange(n) + k) % len(BOX)
        d = np.linalg.norm(states[:, :3] - BOX[m], axis=1)
        ts.append(t)
        tags.append(np.full(n, k))
        anchors.append(m)
        ranges.append(d + rng.normal(0.0, SIGMA_M, n))
    stream = RangeStream(
        np.concatenate(ts), np.concatenate(tags), np.concatenate(anchors), np.concatenate(ranges)
    )
    return stream, len(q_of_tag)


def test_each_tag_gets_the_process_noise_of_its_own_motion() -> None:
    """Three tags of one stream move at q = 0.03, 0.5 and 8 m²/s³: each is found within a factor of 2."""
    truth = [0.03, 0.5, 8.0]
    stream, k = _flight(np.random.default_rng(3), truth)
    res = track_stream(BOX, stream, np.arange(1.0, 60.0, 0.5), k, StreamOptions(sigma=SIGMA_M, q=None))
    assert res.q.shape == (3,)
    np.testing.assert_array_less(np.abs(np.log(res.q / np.array(truth))), np.log(2.0))
    # The track at the chosen q is the one returned.
    again = track_stream(
        BOX, stream, np.arange(1.0, 60.0, 0.5), k, StreamOptions(sigma=SIGMA_M), q_tags=res.q
    )
    np.testing.assert_array_equal(again.filtered.positions, res.filtered.positions)


def test_long_outliers_do_not_call_for_more_process_noise() -> None:
    """A tenth of the ranges read 0.5-3 m long (NLOS): the gate and the Huber cost keep q near the motion's
    q."""
    rng = np.random.default_rng(5)
    stream, k = _flight(rng, [0.5])
    clean = track_stream(BOX, stream, [30.0], k, StreamOptions(sigma=SIGMA_M, q=None)).q[0]
    bad = rng.random(len(stream.t)) < 0.1
    r = stream.range_m + np.where(bad, rng.uniform(0.5, 3.0, len(stream.t)), 0.0)
    nlos = RangeStream(stream.t, stream.tag, stream.anchor, r)
    found = track_stream(BOX, nlos, [30.0], k, StreamOptions(sigma=SIGMA_M, q=None)).q[0]
    assert 0.5 / 2 < clean < 0.5 * 2
    assert found < 2.0 * clean


def test_a_tag_at_rest_gets_the_least_candidate() -> None:
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 20.0, DT_S)
    m = np.arange(len(t)) % len(BOX)
    r = np.linalg.norm(np.array([5.0, 7.0, 2.0]) - BOX[m], axis=1) + rng.normal(0, SIGMA_M, len(t))
    res = track_stream(
        BOX, RangeStream(t, np.zeros(len(t), np.int64), m, r), [10.0], 1, StreamOptions(q=None)
    )
    assert res.q[0] == pytest.approx(Q_GRID[0])


def test_the_least_cost_is_refined_between_candidates() -> None:
    """A cost 99 (log10 q + 0.3)² (with the prior's (log10 q)², least at -0.297) gives q = 10^-0.297; one
    least beyond the grid the grid's end; a tag without scored ranges the prior's q; a flat cost the
    prior's."""
    lg = np.log10(Q_GRID)
    cost = np.stack(
        [99 * (lg + 0.3) ** 2, 1e3 * (lg - 5.0) ** 2, np.zeros_like(lg), np.ones_like(lg)], axis=1
    )
    q = best_q(Q_GRID, cost, np.array([10, 10, 0, 10]), 1.0)
    assert q[0] == pytest.approx(10**-0.297)
    assert q[1] == Q_GRID[-1]
    assert q[2] == 1.0
    assert q[3] == pytest.approx(1.0)


def test_the_cost_counts_only_ranges_every_candidate_scored() -> None:
    nis = np.array([[1.0, np.nan, 4.0], [1.0, 2.0, 100.0]])
    s = np.array([[0.1, 0.1, 0.1], [0.2, 0.2, 0.2]])
    cost, count = innovation_cost(nis, s, np.array([0, 0, 1]), 2, gate=9.0, huber_c=0.0)
    np.testing.assert_array_equal(count, [1, 1])
    np.testing.assert_allclose(cost[:, 0], [np.log(0.1) + 1.0, np.log(0.2) + 1.0])
    np.testing.assert_allclose(cost[:, 1], [np.log(0.1) + 4.0, np.log(0.2) + 9.0])  # capped at the gate


def test_a_tracker_fed_in_chunks_needs_a_stated_q() -> None:
    with pytest.raises(ConfigError, match="process noise q"):
        StreamTracker(BOX, StreamOptions(q=None))


def test_a_tag_without_ranges_keeps_the_default_and_says_so() -> None:
    stream, _ = _flight(np.random.default_rng(2), [0.5], seconds=10.0)
    res = track_stream(BOX, stream, [5.0], 2, StreamOptions(q=None))
    assert res.q[1] == 1.0
    assert res.q_scored[1] == 0 < res.q_scored[0]


def test_bad_process_noises_and_tags_are_errors() -> None:
    stream, _ = _flight(np.random.default_rng(2), [0.5], seconds=2.0)
    with pytest.raises(ConfigError, match="q_tags"):
        track_stream(BOX, stream, [1.0], 1, q_tags=[np.nan])
    with pytest.raises(ConfigError, match="q_tags"):
        track_stream(BOX, stream, [1.0], 1, q_tags=-1.0)
    with pytest.raises(GeometryError, match=r"tag index outside 0\.\.0"):
        track_stream(BOX, RangeStream(stream.t, stream.tag + 1, stream.anchor, stream.range_m), [1.0], 1)


def _held_flight(rng: np.random.Generator, q_of_tag: list[float], seconds: float) -> RangeStream:
    """Tags whose acceleration is white noise of PSD q, held in the box by a weak damped spring (periods of
    20 s across and 5 s in height), one range at a time to each anchor in turn."""
    n = int(seconds / DT_S)
    centre, omega = BOX.mean(axis=0), 2 * np.pi / np.array([20.0, 20.0, 5.0])
    ts, tags, anchors, ranges = [], [], [], []
    for k, q in enumerate(q_of_tag):
        p, v = centre.copy(), np.zeros(3)
        m = (np.arange(n) + k) % len(BOX)
        for i in range(n):
            ts.append(i * DT_S)
            tags.append(k)
            anchors.append(m[i])
            ranges.append(np.linalg.norm(p - BOX[m[i]]) + rng.normal(0.0, SIGMA_M))
            v = (
                v
                + (-(omega**2) * (p - centre) - 1.4 * omega * v) * DT_S
                + np.sqrt(q * DT_S) * rng.normal(size=3)
            )
            p = p + v * DT_S
    return RangeStream(np.array(ts), np.array(tags), np.array(anchors), np.array(ranges))


def test_a_live_run_learns_each_tags_process_noise_as_it_goes() -> None:
    """Chunks of one range per tag every 20 ms, as a live tracker is fed: after 60 s each tag's q is within
    a factor of 2 of its motion's, and no choice is made before the first refresh."""
    stream, k = _held_flight(np.random.default_rng(4), [0.03, 3.0], 60.0), 2
    learner = OnlineProcessNoise(BOX, StreamOptions(sigma=SIGMA_M))
    order = np.argsort(stream.t, kind="stable")
    t, tag, anchor, r = stream.t[order], stream.tag[order], stream.anchor[order], stream.range_m[order]
    first = None
    for i in range(0, len(t), 2):  # both tags' ranges at one time make one chunk
        rows = slice(i, i + 2)
        chunk = RangeStream(t[rows], tag[rows], anchor[rows], r[rows])
        if learner.add(chunk, float(t[i]), k, SIGMA_M) is not None and first is None:
            first = float(t[i])
    assert first is not None and first >= Q_REFRESH_S
    np.testing.assert_array_less(np.abs(np.log(learner.q / np.array([0.03, 3.0]))), np.log(2.0))


def test_a_stated_process_noise_beyond_any_uav_is_an_error() -> None:
    from uwbswarm.live.config import EstimatorConfig
    from uwbswarm.pipeline import SolveOptions

    with pytest.raises(ConfigError, match="--q must be at most 1000"):
        SolveOptions(track="ekf", q=1e9)
    for bad in (0.0, 1e9, float("inf")):
        with pytest.raises(ConfigError, match="--q"):
            EstimatorConfig(accel_psd=bad)
