"""The batched track bank against the tracking package's EKF (one form checked against the other)."""

from __future__ import annotations

import numpy as np
import pytest

from uwbswarm.errors import ConfigError
from uwbswarm.tracking.bank import TrackBank
from uwbswarm.tracking.ekf import ClusterEkf

ANCHORS = np.array(
    [[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0], [0, 0, 7.9], [18, 0, 7.9], [18, 12, 7.9], [0, 12, 7.9]],
    dtype=np.float64,
)
SIGMA_M = 0.1
Q = 1.0
ATOL = 1e-9
DT_S = 0.02


def _truth(t: float, k: int) -> np.ndarray:
    return np.array([9 + 5 * np.cos(0.3 * t + k), 6 + 3 * np.sin(0.3 * t + k), 3 + 0.5 * k])


def test_bank_equals_cluster_ekf_per_uav() -> None:
    rng = np.random.default_rng(11)
    k_tags = 3
    bank = TrackBank(ANCHORS, SIGMA_M, Q, max_gap_s=1.0)
    p0 = np.diag([0.04, 0.04, 0.04, 4.0, 4.0, 4.0])
    start = np.stack([_truth(0.0, k) + rng.normal(0, 0.2, 3) for k in range(k_tags)])
    ids = np.array([7, 2, 30])
    cov0 = np.repeat(p0[None, :3, :3], k_tags, axis=0)
    bank.step(ids, 0.0, np.full((k_tags, 8), np.nan), start, cov0)
    ekfs = [ClusterEkf(ANCHORS, np.r_[start[k], 0, 0, 0][None], p0, q=Q) for k in range(k_tags)]
    for n in range(1, 60):
        t = n * DT_S
        truth = np.stack([_truth(t, k) for k in range(k_tags)])
        ranges = np.linalg.norm(truth[:, None, :] - ANCHORS[None], axis=2) + rng.normal(
            0, SIGMA_M, (k_tags, 8)
        )
        ranges[rng.random((k_tags, 8)) < 0.2] = np.nan  # missing ranges
        if n == 30:
            ranges[1, 3] += 5.0  # a gross outlier the gate must reject in both filters
        step = bank.step(ids, t, ranges, np.full((k_tags, 3), np.nan), np.full((k_tags, 3, 3), np.nan))
        for k, ekf in enumerate(ekfs):
            ekf.predict(DT_S)
            accepted = 0
            for m in range(8):
                if np.isfinite(ranges[k, m]):
                    accepted += ekf.update_anchor(0, m, ranges[k, m], SIGMA_M).accepted
            np.testing.assert_allclose(step.positions[k], ekf.state[0, :3], atol=ATOL)
            np.testing.assert_allclose(step.velocities[k], ekf.state[0, 3:], atol=ATOL)
            np.testing.assert_allclose(step.covariance[k], ekf.p[:3, :3], atol=ATOL)
            assert step.accepted[k] == accepted
    assert np.all(np.linalg.norm(step.positions - truth, axis=1) < 0.2)


def test_gap_restarts_and_unknown_tags_stay_nan() -> None:
    bank = TrackBank(ANCHORS, SIGMA_M, Q, max_gap_s=0.5)
    ids = np.array([1])
    fix = _truth(0.0, 0)[None]
    cov = np.eye(3)[None] * 0.01
    first = bank.step(ids, 0.0, np.full((1, 8), np.nan), fix, cov)
    assert first.started.tolist() == [True]
    # No fix and no live track: nothing to report.
    other = bank.step(
        np.array([2]), 0.1, np.full((1, 8), np.nan), np.full((1, 3), np.nan), np.full((1, 3, 3), np.nan)
    )
    assert np.isnan(other.positions).all() and not other.started.any()
    assert bank.predicted(np.array([1, 2]), 0.2) is not None
    # Silent for longer than max_gap_s: the next fix starts a new track.
    later = _truth(3.0, 0)[None]
    again = bank.step(ids, 3.0, np.full((1, 8), np.nan), later, cov)
    assert again.started.tolist() == [True]
    np.testing.assert_allclose(again.positions, later)
    assert len(bank) == 2


def test_bad_parameters() -> None:
    with pytest.raises(ConfigError, match="expected \\(M, 3\\)"):
        TrackBank(np.zeros((4, 2)))
    with pytest.raises(ConfigError, match="gate probability"):
        TrackBank(ANCHORS, gate_prob=1.5)


def test_inter_uav_ranges_pin_a_tag_that_sees_two_anchors() -> None:
    rng = np.random.default_rng(5)
    others = np.array([[4.0, 3.0, 2.0], [14.0, 9.0, 5.0], [12.0, 2.0, 1.5]])
    ids = np.array([0, 1, 2, 3])
    results = {}
    for with_peers in (False, True):
        bank = TrackBank(ANCHORS, SIGMA_M, Q)
        start = np.vstack([_truth(0.0, 0) + 0.3, others])
        bank.step(ids, 0.0, np.full((4, 8), np.nan), start, np.repeat(np.eye(3)[None] * 0.09, 4, axis=0))
        for n in range(1, 150):
            t = n * DT_S
            truth = np.vstack([_truth(t, 0), others])
            ranges = np.linalg.norm(truth[:, None, :] - ANCHORS[None], axis=2) + rng.normal(
                0, SIGMA_M, (4, 8)
            )
            ranges[0, 2:] = np.nan  # the first UAV hears only two anchors
            peers = tuple(
                (0, j, float(np.linalg.norm(truth[0] - truth[j]) + rng.normal(0, SIGMA_M))) for j in (1, 2, 3)
            )
            step = bank.step(
                ids,
                t,
                ranges,
                np.full((4, 3), np.nan),
                np.full((4, 3, 3), np.nan),
                peers=peers if with_peers else (),
            )
        results[with_peers] = (np.linalg.norm(step.positions[0] - truth[0]), np.trace(step.covariance[0]))
        if with_peers:
            assert step.accepted[0] == 5  # two anchors and three peers
    error_with, trace_with = results[True]
    _, trace_without = results[False]
    assert error_with < 0.2
    assert trace_with < 0.5 * trace_without


def test_diverged_track_asks_for_a_new_fix() -> None:
    bank = TrackBank(ANCHORS, SIGMA_M, Q)
    ids = np.array([4])
    here = _truth(0.0, 0)
    bank.step(ids, 0.0, np.full((1, 8), np.nan), here[None], np.eye(3)[None] * 0.01)
    elsewhere = here + np.array([6.0, -4.0, 1.0])  # the UAV is not where its track says (a wrong start)
    ranges = np.linalg.norm(elsewhere[None] - ANCHORS, axis=1)[None]
    nan_fix, nan_cov = np.full((1, 3), np.nan), np.full((1, 3, 3), np.nan)
    for n in range(1, 6):
        step = bank.step(ids, n * DT_S, ranges, nan_fix, nan_cov)
        assert step.accepted.tolist() == [0]  # every range gated out
    assert bank.predicted(ids, 6 * DT_S) is None  # diverged: the estimator must solve this tag again
    step = bank.step(ids, 6 * DT_S, ranges, elsewhere[None], np.eye(3)[None] * 0.01)
    assert step.started.tolist() == [True]
    np.testing.assert_allclose(step.positions[0], elsewhere)
