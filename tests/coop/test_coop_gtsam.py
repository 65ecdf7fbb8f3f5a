"""The GTSAM backend minimises the same cost as the own sparse solver: positions agree to 1e-6 m."""

from __future__ import annotations

import numpy as np
import pytest
from coop_scenes import BOX, cluster, exact_ranges

from uwbswarm.coop import ClusterStatus, solve_cluster, solve_cluster_gtsam
from uwbswarm.errors import ConfigError, GeometryError

AGREE_M = 1e-6
COV_ATOL = 1e-8


@pytest.mark.parametrize("loss", ["l2", "huber", "cauchy", "tukey"])
def test_gtsam_agrees_with_own_solver(loss: str) -> None:
    rng = np.random.default_rng(21)
    p = cluster(rng, 8)
    d, q = exact_ranges(BOX, p)
    d = d + rng.normal(0, 0.1, d.shape)
    d[0, 1] += 4.0  # one NLOS range
    d[2, :5] = np.nan  # UAV 2 hears three anchors
    q = q + rng.normal(0, 0.1, q.shape)
    x0 = p + rng.normal(0, 0.3, p.shape)
    own = solve_cluster(BOX, d, q, x0=x0, loss=loss, tol=1e-12, max_iter=100)
    graph = solve_cluster_gtsam(BOX, d, q, x0=x0, loss=loss)
    np.testing.assert_allclose(graph.positions, own.positions, atol=AGREE_M)
    np.testing.assert_allclose(graph.covariance, own.covariance, atol=COV_ATOL)
    np.testing.assert_allclose(graph.residuals_anchor, own.residuals_anchor, atol=AGREE_M, equal_nan=True)


def test_gtsam_reports_unobservable_uavs() -> None:
    rng = np.random.default_rng(22)
    p = cluster(rng, 4)
    d, _q = exact_ranges(BOX, p)
    d[3, 2:] = np.nan
    fix = solve_cluster_gtsam(BOX, d, None, x0=p)
    assert fix.status[3] == ClusterStatus.UNOBSERVABLE and np.all(np.isnan(fix.positions[3]))
    np.testing.assert_allclose(fix.positions[:3], p[:3], atol=AGREE_M)


def test_gtsam_bad_inputs() -> None:
    d = np.ones((2, 8))
    with pytest.raises(GeometryError, match="x0 has shape"):
        solve_cluster_gtsam(BOX, d, x0=np.zeros((3, 3)))
    with pytest.raises(ConfigError, match="unknown loss"):
        solve_cluster_gtsam(BOX, d, x0=np.zeros((2, 3)), loss="welsch")
    with pytest.raises(ConfigError, match="max_iter"):
        solve_cluster_gtsam(BOX, d, x0=np.zeros((2, 3)), max_iter=0)
