"""The estimate contract: Status codes and names, Estimates shape checks, the long-form estimate table."""

from __future__ import annotations

import numpy as np
import pytest

from uwbswarm.errors import GeometryError
from uwbswarm.estimate import ESTIMATE_COLUMNS, Estimates, Status, status_names

EXACT = 1e-12

BASE_COLUMNS = ["x", "y", "z", "sigma_x", "sigma_y", "sigma_z", "cov_xy", "cov_xz", "cov_yz"]


def _estimates(
    n: int = 3, k: int = 2, *, key: str = "t", velocities: bool = False, channel: int | None = None
) -> Estimates:
    rng = np.random.default_rng(20)
    root = rng.normal(0.0, 0.1, (n, k, 3, 3))
    cov = root @ np.swapaxes(root, -1, -2) + 1e-4 * np.eye(3)  # positive-definite
    status = np.zeros((n, k), np.int64)
    status[0, 1] = int(Status.TOO_FEW_RANGES)
    return Estimates(
        key=key,
        times=np.arange(n, dtype=np.float64) + (0.25 if key == "t" else 0.0),
        tag_ids=4 + 5 * np.arange(k, dtype=np.int64),
        positions=rng.uniform(0.0, 10.0, (n, k, 3)),
        covariance=cov,
        n_ranges=rng.integers(0, 9, (n, k)),
        status=status,
        velocities=rng.normal(0.0, 1.0, (n, k, 3)) if velocities else None,
        channel=channel,
        method="test",
    )


def test_status_names_map_codes_to_names_in_shape() -> None:
    names = status_names(np.array([[0, 1], [7, 9]]))
    assert names.shape == (2, 2)
    assert names.tolist() == [["OK", "TOO_FEW_RANGES"], ["GATED", "UNOBSERVABLE"]]
    assert status_names([]).shape == (0,)


@pytest.mark.parametrize("code", [-1, int(max(Status)) + 1])
def test_status_names_reject_unknown_codes(code: int) -> None:
    with pytest.raises(GeometryError, match=f"status code {code} is not a Status"):
        status_names([0, code])


def test_status_aliases() -> None:
    from uwbswarm.coop import ClusterStatus
    from uwbswarm.solvers import FixStatus

    assert Status.COPLANAR_AMBIGUOUS is Status.AMBIGUOUS
    assert Status(3).name == "AMBIGUOUS"  # the alias never shows up as a name
    assert FixStatus is Status
    assert ClusterStatus is Status


def test_status_values_are_fixed() -> None:
    # The codes are written to files and compared across modules: they must never move.
    expected = {
        "OK": 0,
        "TOO_FEW_RANGES": 1,
        "SINGULAR": 2,
        "AMBIGUOUS": 3,
        "ILL_CONDITIONED": 4,
        "NOT_CONVERGED": 5,
        "INCONSISTENT": 6,
        "GATED": 7,
        "PREDICTED": 8,
        "UNOBSERVABLE": 9,
    }
    assert {s.name: int(s) for s in Status} == expected


@pytest.mark.parametrize(
    ("field", "shape"),
    [
        ("positions", (3, 2, 2)),
        ("covariance", (3, 2, 3)),
        ("n_ranges", (3,)),
        ("status", (2, 2)),
        ("velocities", (3, 3, 3)),
    ],
)
def test_estimates_shape_checks(field: str, shape: tuple[int, ...]) -> None:
    good = _estimates(velocities=True)
    kwargs = {
        "key": good.key,
        "times": good.times,
        "tag_ids": good.tag_ids,
        "positions": good.positions,
        "covariance": good.covariance,
        "n_ranges": good.n_ranges,
        "status": good.status,
        "velocities": good.velocities,
    }
    kwargs[field] = np.zeros(shape)
    with pytest.raises(GeometryError, match=rf"estimates: {field} have shape \({shape[0]},"):
        Estimates(**kwargs)  # type: ignore[arg-type]


def test_estimates_key_must_be_t_or_epoch() -> None:
    good = _estimates()
    with pytest.raises(GeometryError, match="key 'time'; expected 't' or 'epoch'"):
        Estimates(
            "time", good.times, good.tag_ids, good.positions, good.covariance, good.n_ranges, good.status
        )


def test_estimates_properties() -> None:
    est = _estimates()
    np.testing.assert_allclose(
        est.sigma**2, np.diagonal(est.covariance, axis1=-2, axis2=-1), rtol=EXACT, atol=EXACT
    )
    assert est.ok.tolist() == [[True, False], [True, True], [True, True]]
    assert est.status_counts() == {"OK": 5, "TOO_FEW_RANGES": 1}


@pytest.mark.parametrize(
    ("key", "velocities", "with_channel"),
    [("t", False, False), ("t", True, False), ("epoch", False, True), ("epoch", True, True)],
)
def test_to_frame_columns_in_documented_order(key: str, velocities: bool, with_channel: bool) -> None:
    est = _estimates(key=key, velocities=velocities, channel=3 if with_channel else None)
    frame = est.to_frame(with_channel=with_channel)
    expected = [key, "tag_id"] + (["channel"] if with_channel else []) + BASE_COLUMNS
    expected += ["vx", "vy", "vz"] if velocities else []
    expected += ["n_ranges", "status"]
    assert list(frame.columns) == expected
    # The documented order is ESTIMATE_COLUMNS with the optional ones left out.
    assert [c for c in frame.columns if c in ESTIMATE_COLUMNS] == [
        c for c in ESTIMATE_COLUMNS if c in frame.columns
    ]
    n, k = est.positions.shape[:2]
    assert len(frame) == n * k
    # Rows run time-major: (t0, tag a), (t0, tag b), (t1, tag a), ...
    np.testing.assert_array_equal(frame[key].to_numpy(), np.repeat(est.times, k))
    np.testing.assert_array_equal(frame["tag_id"].to_numpy(), np.tile(est.tag_ids, n))
    np.testing.assert_array_equal(frame[["x", "y", "z"]].to_numpy(), est.positions.reshape(-1, 3))
    np.testing.assert_array_equal(frame["cov_xz"].to_numpy(), est.covariance[..., 0, 2].reshape(-1))
    assert frame["status"].tolist()[:2] == ["OK", "TOO_FEW_RANGES"]
    if key == "epoch":
        assert frame["epoch"].dtype == np.int64
    if with_channel:
        assert (frame["channel"] == 3).all()
    if velocities:
        assert est.velocities is not None
        np.testing.assert_array_equal(frame[["vx", "vy", "vz"]].to_numpy(), est.velocities.reshape(-1, 3))


def test_to_frame_channel_of_fused_estimates_is_minus_one() -> None:
    frame = _estimates(channel=None).to_frame(with_channel=True)
    assert (frame["channel"] == -1).all()


def test_fix_results_become_estimates() -> None:
    from uwbswarm.solvers import solve

    rng = np.random.default_rng(3)
    anchors = rng.uniform(0, 10, (8, 3))
    truth = rng.uniform(2, 8, (4, 2, 3))
    fix = solve(anchors, np.linalg.norm(truth[:, :, None] - anchors, axis=-1))
    est = fix.to_estimates(np.arange(4), tag_ids=[5, 9])
    assert est.key == "epoch" and est.tag_ids.tolist() == [5, 9] and est.method == fix.method
    np.testing.assert_allclose(est.positions, truth, atol=1e-6)
    assert (est.status == Status.OK).all()
    one = solve(anchors, np.linalg.norm(truth[:, 0, None] - anchors, axis=-1)).to_estimates(
        np.arange(4), key="t"
    )
    assert one.positions.shape == (4, 1, 3) and one.tag_ids.tolist() == [1]


def test_a_tag_tag_range_carries_its_noise_link_and_the_pair_mean_of_common_biases() -> None:
    from uwbswarm.estimate import inter_range_sigma

    # Two tags alike at 0.2 m: their mean has variance 0.2² / 2.
    assert inter_range_sigma(0.05, 0.1, 0.2) == pytest.approx(np.sqrt(0.05**2 + 0.1**2 + 0.02))
    # One deviation per tag: the mean of their squares stands for a pair's.
    assert inter_range_sigma(0.05, 0.0, np.array([0.1, 0.3])) == pytest.approx(np.sqrt(0.05**2 + 0.025))
    assert inter_range_sigma(0.05, 0.0, 0.0) == pytest.approx(0.05)
