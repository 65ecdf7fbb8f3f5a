"""Time association (interpolated truth) and rigid alignment, on trajectories with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from uwbswarm.analysis.align import (
    DEFAULT_T_MAX_DIFF_INTERVALS,
    AlignMode,
    default_max_diff,
    fit_alignment,
    interpolate_truth,
)
from uwbswarm.errors import ConfigError, GeometryError

ATOL_M = 1e-9
#: At absolute receive times (~1.6e9 s) a float64 time resolves ~2.4e-7 s; at 1 m/s that is the error.
ATOL_ABS_TIME_M = 1e-6
VELOCITY = np.array([1.0, -0.5, 0.25])  # m/s
START = np.array([2.0, 3.0, 1.0])  # m


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' formula, R = I + sin(a) K + (1 - cos(a)) K^2."""
    a = axis / np.linalg.norm(axis)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


@pytest.mark.parametrize(("t0", "atol"), [(0.0, ATOL_M), (1.6e9, ATOL_ABS_TIME_M)])
def test_interpolation_is_exact_on_a_linear_trajectory(t0: float, atol: float) -> None:
    rng = np.random.default_rng(7)
    tt = t0 + np.cumsum(rng.uniform(0.008, 0.012, 500))  # jittered 100 Hz motion capture
    truth = START + (tt - t0)[:, None] * VELOCITY
    query = rng.uniform(tt[0], tt[-1], 300)
    m = interpolate_truth(tt, truth, query, max_diff=0.05)
    assert m.matched.all()
    np.testing.assert_allclose(m.positions, START + (query - t0)[:, None] * VELOCITY, atol=atol)


def test_a_query_on_a_truth_sample_takes_it() -> None:
    tt = np.array([0.0, 1.0, 5.0])
    truth = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [9.0, 9.0, 9.0]])
    # t = 1 sits on a sample whose right neighbour is 4 s away: still matched, exactly.
    m = interpolate_truth(tt, truth, np.array([1.0, 0.5]), max_diff=0.6)
    assert m.matched.tolist() == [True, True]
    np.testing.assert_allclose(m.positions, [[1.0, 0.0, 0.0], [0.5, 0.0, 0.0]], atol=ATOL_M)


def test_gaps_and_the_span_are_not_interpolated_across() -> None:
    # 10 Hz truth on [0, 1] and [2, 3]: a 1 s outage in between.
    tt = np.r_[np.arange(0.0, 1.01, 0.1), np.arange(2.0, 3.01, 0.1)]
    truth = tt[:, None] * VELOCITY
    query = np.array([-0.5, 0.55, 1.1, 1.5, 1.9, 2.45, 3.2])
    m = interpolate_truth(tt, truth, query, max_diff=0.25)
    assert m.matched.tolist() == [False, True, False, False, False, True, False]
    assert m.outside.tolist() == [True, False, False, False, False, False, True]
    assert m.in_gap.tolist() == [False, False, True, True, True, False, False]
    assert (m.matched.astype(int) + m.outside + m.in_gap == 1).all()
    assert np.isnan(m.positions[~m.matched]).all()
    # With a max_diff wider than the outage the same query is interpolated across it.
    assert interpolate_truth(tt, truth, np.array([1.5]), max_diff=0.6).matched.all()


def test_default_max_diff_is_a_multiple_of_the_median_interval() -> None:
    tags = [np.arange(0.0, 10.0, 0.01), np.r_[np.arange(0.0, 5.0, 0.01), np.arange(6.0, 8.0, 0.01)]]
    max_diff, median = default_max_diff(tags)
    assert median == pytest.approx(0.01)
    assert max_diff == pytest.approx(DEFAULT_T_MAX_DIFF_INTERVALS * 0.01)


@pytest.mark.parametrize(
    ("tt", "match"),
    [
        (np.array([0.0, 1.0, 1.0]), "strictly increasing"),
        (np.array([0.0]), "n >= 2"),
    ],
)
def test_bad_truth_times_are_refused(tt: np.ndarray, match: str) -> None:
    with pytest.raises(GeometryError, match=match):
        interpolate_truth(tt, np.zeros((tt.size, 3)), np.array([0.5]), max_diff=1.0)


def test_se3_alignment_recovers_a_known_rigid_motion() -> None:
    rng = np.random.default_rng(3)
    r_true = _rotation(np.array([0.3, -0.2, 1.0]), 0.4)
    t_true = np.array([1.5, -2.0, 0.3])
    est = rng.uniform(-10.0, 10.0, (50, 3))
    truth = est @ r_true.T + t_true
    al = fit_alignment(est, truth, "se3")
    np.testing.assert_allclose(al.rotation, r_true, atol=ATOL_M)
    np.testing.assert_allclose(al.translation, t_true, atol=ATOL_M)
    np.testing.assert_allclose(al.apply(est), truth, atol=ATOL_M)
    assert al.angle == pytest.approx(0.4, abs=ATOL_M)
    np.testing.assert_allclose(al.axis, np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0]))
    assert al.count == 50


def test_se3_on_a_planar_flight_is_a_rotation_not_a_mirror() -> None:
    # All estimates at one height (a 2-D run): H has rank 2, and det(R) = +1 must still hold.
    rng = np.random.default_rng(4)
    r_true = _rotation(np.array([0.0, 0.0, 1.0]), -0.7)
    est = np.c_[rng.uniform(-5.0, 5.0, (40, 2)), np.full(40, 1.2)]
    truth = est @ r_true.T + np.array([0.2, 0.1, 0.0])
    al = fit_alignment(est, truth, AlignMode.SE3)
    assert np.linalg.det(al.rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(al.rotation, r_true, atol=ATOL_M)


def test_translation_alignment_removes_the_mean_offset() -> None:
    rng = np.random.default_rng(5)
    truth = rng.uniform(-3.0, 3.0, (20, 3))
    est = truth + np.array([0.5, -0.25, 0.1]) + rng.normal(0.0, 0.01, (20, 3))
    est[3] = np.nan  # a missing fix is left out of the fit
    al = fit_alignment(est, truth, "translation")
    ok = np.isfinite(est).all(axis=1)
    np.testing.assert_allclose(al.translation, (truth[ok] - est[ok]).mean(axis=0), atol=ATOL_M)
    np.testing.assert_allclose(al.rotation, np.eye(3))
    assert al.count == 19
    assert np.isnan(al.apply(est)[3]).all()


def test_alignment_rotates_a_covariance() -> None:
    r = _rotation(np.array([0.0, 0.0, 1.0]), np.pi / 2)
    al = fit_alignment(np.eye(3) * 2.0, (np.eye(3) * 2.0) @ r.T, "se3")
    cov = np.diag([4.0, 1.0, 0.25])
    np.testing.assert_allclose(al.apply_covariance(cov), np.diag([1.0, 4.0, 0.25]), atol=ATOL_M)


@pytest.mark.parametrize(
    ("est", "mode", "match"),
    [
        (np.c_[np.arange(5.0), np.zeros(5), np.zeros(5)], "se3", "collinear"),
        (np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 0.0]]), "se3", "at least 3"),
        (np.full((2, 3), np.nan), "translation", "at least 1"),
    ],
)
def test_alignment_that_cannot_be_fitted_says_why(est: np.ndarray, mode: str, match: str) -> None:
    with pytest.raises(GeometryError, match=match):
        fit_alignment(est, est + 1.0, mode)


def test_unknown_alignment_lists_the_choices() -> None:
    with pytest.raises(ConfigError, match="unknown alignment 'sim3'; expected one of none, translation, se3"):
        fit_alignment(np.zeros((3, 3)), np.zeros((3, 3)), "sim3")
