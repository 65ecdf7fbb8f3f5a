"""Kalman filter and RTS smoother on per-epoch fixes (uwbswarm.tracking.track_fixes)."""

from __future__ import annotations

import numpy as np
import pytest
from tracking_scenes import cv_truth

from uwbswarm.errors import ConfigError, GeometryError
from uwbswarm.tracking import cv_process_noise, cv_transition, track_fixes
from uwbswarm.tracking.fixes import VELOCITY_SIGMA0

DT, Q = 0.5, 0.4


def _flight(
    rng: np.random.Generator, n: int, k: int, sd: float = 0.3
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Truth (N, K, 3) from the CV model, noisy fixes, their covariances (N, K, 3, 3), times."""
    truth = np.stack(
        [cv_truth(rng, n, DT, Q, np.r_[5.0 * u, 0, 3, 1, 0, 0])[:, :3] for u in range(k)], axis=1
    )
    # Anisotropic, epoch-varying covariances: the filter must use each one.
    a = rng.normal(size=(n, k, 3, 3)) * sd
    cov = a @ a.transpose(0, 1, 3, 2) + 0.01 * np.eye(3)
    fixes = truth + np.einsum("nkij,nkj->nki", np.linalg.cholesky(cov), rng.standard_normal((n, k, 3)))
    return truth, fixes, cov, DT * np.arange(n)


def _rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.nanmean(np.sum((a - b) ** 2, axis=-1))))


def test_filter_and_smoother_beat_the_fixes_and_are_consistent() -> None:
    rng = np.random.default_rng(7)
    truth, fixes, cov, t = _flight(rng, 400, 3)
    track = track_fixes(fixes, cov, t, q=Q)
    e_fix, e_kf, e_rts = _rmse(fixes, truth), _rmse(track.filtered, truth), _rmse(track.positions, truth)
    assert e_rts < 0.85 * e_kf < 0.85 * e_fix
    # Right model: the NIS of the fixes is chi-square(3) (mean 3), and the smoother's covariance is honest.
    assert 2.7 < np.nanmean(track.nis[1:]) < 3.3
    err = track.positions - truth
    nees = np.einsum("nki,nkij,nkj->nk", err, np.linalg.inv(track.covariance[..., :3, :3]), err)
    assert 2.6 < nees.mean() < 3.4
    assert track.accepted.mean() > 0.99 and track.method == "rts-fixes"


def test_smoother_equals_the_batch_least_squares_solution() -> None:
    """Linear-Gaussian: RTS gives the MAP of all states (dense normal equations, solved here directly)."""
    rng = np.random.default_rng(3)
    n = 25
    _truth, fixes, cov, _t = _flight(rng, n, 1)
    t = np.cumsum(rng.uniform(0.2, 1.0, n))  # uneven steps
    track = track_fixes(fixes, cov, t, q=Q, gate_prob=None)
    info = np.zeros((6 * n, 6 * n))
    vec = np.zeros(6 * n)
    for e in range(n):
        w = np.linalg.inv(cov[e, 0])
        info[6 * e : 6 * e + 3, 6 * e : 6 * e + 3] += w
        vec[6 * e : 6 * e + 3] += w @ fixes[e, 0]
    info[3:6, 3:6] += np.eye(3) / VELOCITY_SIGMA0**2  # the start: at rest +- VELOCITY_SIGMA0
    for e in range(1, n):
        dt = t[e] - t[e - 1]
        a = np.zeros((6, 6 * n))
        a[:, 6 * e : 6 * e + 6] = np.eye(6)
        a[:, 6 * (e - 1) : 6 * e] = -cv_transition(dt)
        info += a.T @ np.linalg.inv(cv_process_noise(dt, Q)) @ a
    batch = np.linalg.solve(info, vec).reshape(n, 6)
    np.testing.assert_allclose(track.positions[:, 0], batch[:, :3], atol=1e-8)
    np.testing.assert_allclose(track.velocities[:, 0], batch[:, 3:], atol=1e-8)
    blocks = np.arange(6 * n).reshape(n, 6)  # the marginal covariance of each epoch's state
    marginal = np.linalg.inv(info)[blocks[:, :, None], blocks[:, None, :]]
    np.testing.assert_allclose(track.covariance[:, 0], marginal, atol=1e-8)


def test_uavs_are_independent_and_batched_like_one_at_a_time() -> None:
    rng = np.random.default_rng(5)
    _truth, fixes, cov, t = _flight(rng, 60, 4)
    fixes[10:20, 2] = np.nan  # a gap in one UAV only
    together = track_fixes(fixes, cov, t, q=Q)
    for u in range(4):
        alone = track_fixes(fixes[:, u], cov[:, u], t, q=Q)
        np.testing.assert_allclose(together.positions[:, u], alone.positions[:, 0], atol=1e-9)
        np.testing.assert_allclose(together.filtered[:, u], alone.filtered[:, 0], atol=1e-9)


def test_gaps_late_starts_and_uavs_without_fixes() -> None:
    rng = np.random.default_rng(11)
    truth, fixes, cov, t = _flight(rng, 80, 3)
    fixes[:15, 0] = np.nan  # starts late
    fixes[30:45, 1] = np.nan  # a gap: bridged by the motion model
    fixes[:, 2] = np.nan  # never seen
    track = track_fixes(fixes, cov, t, q=Q)
    assert np.isnan(track.positions[:15, 0]).all() and np.isfinite(track.positions[15:, 0]).all()
    assert track.restarts[15, 0] and not track.accepted[:15, 0].any()
    assert np.isfinite(track.positions[30:45, 1]).all()
    assert _rmse(track.positions[30:45, 1], truth[30:45, 1]) < 3.0
    assert np.isnan(track.positions[:, 2]).all() and not track.accepted[:, 2].any()


def test_gross_fix_is_gated_and_a_jump_restarts_the_track() -> None:
    rng = np.random.default_rng(13)
    truth, fixes, cov, t = _flight(rng, 60, 1, sd=0.1)
    fixes[20, 0] += 30.0  # one gross fix: rejected, the track goes on
    track = track_fixes(fixes, cov, t, q=Q)
    assert not track.accepted[20, 0] and track.accepted[21:, 0].all()
    assert np.linalg.norm(track.positions[20, 0] - truth[20, 0]) < 1.0
    jumped = fixes.copy()
    jumped[40:, 0] += 25.0  # the fixes really moved: after 3 rejections the track follows
    track = track_fixes(jumped, cov, t, q=Q)
    assert track.restarts[42, 0] and track.restarts.sum() == 2  # the start and the restart
    assert np.linalg.norm(track.positions[50, 0] - jumped[50, 0]) < 1.0
    without_gate = track_fixes(fixes, cov, t, q=Q, gate_prob=None)
    assert without_gate.accepted.all() and not without_gate.restarts[1:].any()


def test_bad_input_is_named() -> None:
    fixes, cov, t = np.zeros((5, 2, 3)), np.tile(np.eye(3), (5, 2, 1, 1)), np.arange(5.0)
    with pytest.raises(GeometryError, match="positions have shape"):
        track_fixes(np.zeros((5, 2)), cov, t)
    with pytest.raises(GeometryError, match="covariances have shape"):
        track_fixes(fixes, cov[:, :1], t)
    with pytest.raises(GeometryError, match="times decrease"):
        track_fixes(fixes, cov, t[::-1])
    with pytest.raises(GeometryError, match="times have shape"):
        track_fixes(fixes, cov, t[:4])
    for kw in ({"q": -1.0}, {"scale": 0.0}, {"gate_prob": 1.0}):
        with pytest.raises(ConfigError, match="gate_prob"):
            track_fixes(fixes, cov, t, **kw)  # type: ignore[arg-type]
    filtered = track_fixes(fixes[:, 0], cov[:, 0], t, smooth=False)
    assert filtered.method == "kf-fixes"
    np.testing.assert_array_equal(filtered.positions, filtered.filtered)
