"""Metric unit tests against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from uwbswarm.analysis.metrics import (
    Metric,
    ecdf,
    error_3d,
    error_authors,
    error_xy,
    error_z,
    errors,
    evaluate_positions,
    summarize,
)
from uwbswarm.errors import ConfigError, GeometryError

ATOL_M = 1e-12

TRUTH = np.zeros((4, 3))
# Errors (3,4,0) -> 3-D 5, xy 5, z 0; (0,0,2) -> 2, 0, 2; (1,2,2) -> 3, sqrt 5, 2; (6,0,8) -> 10, 6, 8.
EST = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 2.0], [1.0, 2.0, 2.0], [6.0, 0.0, 8.0]])


def test_per_sample_errors_hand_computed() -> None:
    np.testing.assert_allclose(error_3d(EST, TRUTH), [5.0, 2.0, 3.0, 10.0], atol=ATOL_M)
    np.testing.assert_allclose(error_authors(EST, TRUTH), np.array([5.0, 2.0, 3.0, 10.0]) / np.sqrt(3.0))
    np.testing.assert_allclose(error_xy(EST, TRUTH), [5.0, 0.0, np.sqrt(5.0), 6.0], atol=ATOL_M)
    np.testing.assert_allclose(error_z(EST, TRUTH), [0.0, 2.0, 2.0, 8.0], atol=ATOL_M)
    np.testing.assert_allclose(errors(EST, TRUTH, "3d"), error_3d(EST, TRUTH))


def test_authors_metric_is_rms_over_axes() -> None:
    # e = (1, 1, 1): sqrt(3 / 3) = 1; e = (3, 0, 0): sqrt(9 / 3) = sqrt(3).
    est = np.array([[1.0, 1.0, 1.0], [3.0, 0.0, 0.0]])
    np.testing.assert_allclose(error_authors(est, np.zeros((2, 3))), [1.0, np.sqrt(3.0)], atol=ATOL_M)


def test_translation_invariant_and_batched_shapes() -> None:
    shift = np.array([10.0, -3.0, 7.0])
    est = np.broadcast_to(EST, (2, 4, 3)) + shift
    tru = np.broadcast_to(TRUTH, (2, 4, 3)) + shift
    out = error_3d(est, tru)
    assert out.shape == (2, 4)
    np.testing.assert_allclose(out[1], [5.0, 2.0, 3.0, 10.0], atol=1e-9)


def test_summarize_hand_computed() -> None:
    s = summarize([1.0, 2.0, 3.0, 4.0, np.nan])
    assert s.count == 4 and s.n_missing == 1
    assert s.mean == pytest.approx(2.5)
    assert s.median == pytest.approx(2.5)
    assert s.rmse == pytest.approx(np.sqrt(30.0 / 4.0))
    # Linear interpolation: position 0.95 * 3 = 2.85 between 3 and 4 -> 3.85.
    assert s.p95 == pytest.approx(3.85)
    assert s.max == 4.0


def test_summarize_empty_is_nan_not_error() -> None:
    s = summarize([np.nan, np.nan])
    assert s.count == 0 and s.n_missing == 2
    assert np.isnan(s.mean) and np.isnan(s.p95)


def test_ecdf_steps() -> None:
    x, p = ecdf([3.0, 1.0, np.nan, 2.0])
    np.testing.assert_array_equal(x, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(p, [1 / 3, 2 / 3, 1.0])


def test_evaluate_positions_cep_and_bias() -> None:
    m = evaluate_positions(EST, TRUTH)
    # Horizontal errors sorted: 0, sqrt5, 5, 6 -> median (sqrt5 + 5) / 2.
    assert m.cep50 == pytest.approx((np.sqrt(5.0) + 5.0) / 2.0)
    # 95 %: position 2.85 between 5 and 6 -> 5.85.
    assert m.cep95 == pytest.approx(5.85)
    # 3-D sorted 2, 3, 5, 10: median 4, p95 at 2.85 -> 5 + 0.85 * 5 = 9.25.
    assert m.sep50 == pytest.approx(4.0)
    assert m.sep95 == pytest.approx(9.25)
    np.testing.assert_allclose(m.bias, [2.5, 1.5, 3.0])
    assert m.e3d.mean == pytest.approx(5.0)
    assert m.authors.mean == pytest.approx(5.0 / np.sqrt(3.0))
    assert m.summary("z").max == 8.0
    assert set(m.as_dict()) >= {"authors", "3d", "xy", "z", "cep50"}


def test_missing_fix_counted() -> None:
    est = EST.copy()
    est[1] = np.nan
    m = evaluate_positions(est, TRUTH)
    assert m.e3d.count == 3 and m.e3d.n_missing == 1


@pytest.mark.parametrize(
    ("est", "tru"),
    [(np.zeros((4, 3)), np.zeros((3, 3))), (np.zeros((4, 2)), np.zeros((4, 2))), (np.zeros(3), 0.0)],
)
def test_bad_shapes_raise(est: np.ndarray, tru: np.ndarray) -> None:
    with pytest.raises(GeometryError, match="expected the same shape"):
        error_3d(est, tru)


def test_metric_parse() -> None:
    assert Metric.parse("AUTHORS") is Metric.AUTHORS
    assert Metric.parse(Metric.Z) is Metric.Z
    with pytest.raises(ConfigError, match="expected one of authors, 3d, xy, z"):
        Metric.parse("rmse")
