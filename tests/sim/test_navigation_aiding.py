"""Closed-loop navigation, GNSS / VIO models, lidar ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from uwbswarm.errors import ConfigError
from uwbswarm.sim import (
    Feedback,
    GnssModel,
    TiersFlight,
    VioModel,
    distance_to_path,
    run_closed_loop,
    run_closed_loop_batch,
    sample_path,
    simulate_point_clouds,
    square_path,
    tiers_scene,
    track_uav,
)
from uwbswarm.sim.navigation import fast_fixes
from uwbswarm.solvers import solve_gauss_newton

FIX_ATOL_M = 1e-6


def _fly(sep: float, feedback: str, seed: int = 1) -> tuple[float, float, float]:
    res = run_closed_loop(
        tiers_scene(sep),
        square_path(altitude_m=5.0),
        np.random.default_rng(seed),
        feedback=feedback,
        speed_mps=3.0,
    )
    return (
        float(np.median(res.positioning_xy_m)),
        float(np.median(res.navigation_xy_m)),
        float(np.median(res.positioning_z_m)),
    )


def test_wider_anchors_position_better_and_nav_error_below_positioning() -> None:
    small_pos, small_nav, _ = _fly(0.6, "epoch")
    wide_pos, wide_nav, wide_z = _fly(12.0, "epoch")
    assert wide_pos < small_pos / 3
    assert small_nav < small_pos and wide_nav < wide_pos
    # Paper: with fixed beacons > 10 m apart the navigation error stays around 10 cm.
    assert wide_nav < 0.2
    assert wide_z < wide_pos


def test_truth_feedback_flies_the_path() -> None:
    _, nav, _ = _fly(3.0, "truth")
    assert nav < 0.15  # only the gusts and the 3 m/s corners move it off the path


def test_tracked_feedback_smooths_fixes() -> None:
    epoch_pos, _, _ = _fly(1.2, "epoch", seed=4)
    tracked_pos, _, _ = _fly(1.2, "tracked", seed=4)
    assert tracked_pos < epoch_pos


def test_result_shapes_and_ranges_recorded() -> None:
    res = run_closed_loop(
        tiers_scene(4.0), TiersFlight.SQUARE5.waypoints(), np.random.default_rng(0), n_tags=2, speed_mps=4.0
    )
    n = len(res.times_s)
    assert res.truth.shape == res.estimate.shape == (n, 3)
    assert res.ranges_m.shape == (n, 2, 4) and np.isfinite(res.ranges_m).all()
    true_r = np.linalg.norm(
        res.truth[:, None, None] + res.tag_offsets_m[None, :, None] - tiers_scene(4.0).anchors, axis=-1
    )
    assert np.median(np.abs(res.ranges_m - true_r)) < 0.2  # ranges taken during the round, sigma 0.1 m


def test_batch_runs_are_independent_and_seeded() -> None:
    a = run_closed_loop_batch(
        tiers_scene(3.0), square_path(), np.random.default_rng(9), runs=3, speed_mps=4.0
    )
    b = run_closed_loop_batch(
        tiers_scene(3.0), square_path(), np.random.default_rng(9), runs=3, speed_mps=4.0
    )
    assert len(a) == 3
    np.testing.assert_array_equal(a[1].estimate, b[1].estimate)
    assert not np.array_equal(a[0].estimate, a[1].estimate)


def test_fast_fixes_equal_solver_fixes() -> None:
    rng = np.random.default_rng(2)
    anchors = tiers_scene(3.0).anchors
    x = rng.uniform([-3, -3, 3], [3, 3, 15], (20, 3))
    r = np.linalg.norm(x[:, None] - anchors, axis=-1) + rng.normal(0, 0.05, (20, 4))
    fast, cov = fast_fixes(anchors, r, x + 0.3, 0.1, iterations=20)
    ref = solve_gauss_newton(anchors, r, sigma=0.1, x0=x + 0.3).positions
    np.testing.assert_allclose(fast, ref, atol=FIX_ATOL_M)
    assert cov.shape == (20, 3, 3)
    bad, _ = fast_fixes(anchors, np.full((1, 4), np.nan), x[:1], 0.1)
    assert np.isnan(bad).all()


def test_closed_loop_bad_inputs() -> None:
    with pytest.raises(ConfigError, match="feedback 'gps'"):
        run_closed_loop(tiers_scene(3.0), square_path(), np.random.default_rng(0), feedback="gps")
    with pytest.raises(ConfigError, match="solver"):
        run_closed_loop(tiers_scene(3.0), square_path(), np.random.default_rng(0), solver="magic")
    assert Feedback.parse("TRACKED") is Feedback.TRACKED


def test_distance_to_path_splits_xy_and_z() -> None:
    w = np.array([[0.0, 0, 0], [0, 0, 30]])
    xy, z = distance_to_path(np.array([[3.0, 4.0, 10.0], [0, 0, 35.0]]), w)
    np.testing.assert_allclose(xy, [5.0, 0.0])
    np.testing.assert_allclose(z, [0.0, 5.0])


def test_gnss_biased_correlated_with_outages() -> None:
    t = np.arange(0.0, 600.0, 1.0)
    truth = np.zeros((len(t), 3))
    track = GnssModel(outage_rate_hz=1 / 60).apply(t, truth, np.random.default_rng(3))
    e = track.positions[track.valid]
    assert 0.0 < (~track.valid).mean() < 0.5  # some outages, not all
    assert np.isnan(track.positions[~track.valid]).all()
    lag1 = np.corrcoef(e[1:, 0], e[:-1, 0])[0, 1]
    assert lag1 > 0.8  # strongly time-correlated
    assert np.abs(np.median(e, axis=0)).max() > 0.1  # biased
    with pytest.raises(ConfigError, match="increase"):
        GnssModel().apply([1.0, 0.0], np.zeros((2, 3)), np.random.default_rng(0))


def test_vio_drifts_and_is_lost_above_height() -> None:
    t = np.arange(0.0, 60.0, 0.1)
    truth = sample_path(np.array([[0.0, 0, 1], [0, 0, 20]]), 0.5, t)
    track = VioModel().apply(t, truth, np.random.default_rng(5))
    err = np.linalg.norm(track.positions - truth, axis=1)
    assert err[0] == 0.0
    assert track.valid[0] and not track.valid[-1]
    assert err[~track.valid].mean() > 10 * err[track.valid].mean()


def test_lidar_tracker_follows_uav_within_decimetres() -> None:
    t = np.arange(0.0, 20.0, 0.1)
    truth = sample_path(square_path(altitude_m=5.0), 1.0, t) + np.array([3.0, 0.0, 0.0])
    rng = np.random.default_rng(6)
    track = track_uav(simulate_point_clouds(truth, rng), truth[0], 0.1)
    err = np.linalg.norm(track.positions - truth, axis=1)
    assert np.median(err) < 0.25  # the paper's ground truth is good to about 10 cm
    assert track.n_points.min() > 0
    with pytest.raises(ConfigError, match="positive"):
        track_uav([], truth[0], 0.0)
