"""GTSAM range-factor helpers shared by the coop and tracking graphs."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from uwbswarm.coop import solve_cluster_gtsam
from uwbswarm.errors import ConfigError
from uwbswarm.solvers import Loss
from uwbswarm.solvers.factors import add_anchors, anchor_key, range_noise


def test_range_noise_losses() -> None:
    assert isinstance(range_noise(0.1), gtsam.noiseModel.Isotropic)
    for loss in ("huber", Loss.CAUCHY, "Tukey"):
        assert isinstance(range_noise(0.1, loss), gtsam.noiseModel.Robust)
    # A whitened residual of 3 sigma under Huber(1.345): weight 1.345 / 3.
    noise = range_noise(0.2, "huber")
    w = noise.robust().weight(3.0)
    assert w == pytest.approx(1.345 / 3.0)
    assert range_noise(0.2, "huber", loss_scale=2.0).robust().weight(3.0) == pytest.approx(2.0 / 3.0)
    with pytest.raises(ConfigError, match="unknown loss 'fair'; expected one of l2, huber, cauchy, tukey"):
        range_noise(0.1, "fair")


def test_anchors_are_pinned_variables() -> None:
    anchors = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 1.0]])
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    add_anchors(graph, values, anchors)
    assert graph.size() == 2 and anchor_key(0) != anchor_key(1)
    np.testing.assert_array_equal(values.atPoint3(anchor_key(1)), anchors[1])


def test_gtsam_cluster_backend_still_solves() -> None:
    anchors = np.array([[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0], [0, 0, 8], [18, 12, 8]], float)
    p = np.array([[4.0, 5.0, 2.0], [12.0, 7.0, 3.0]])
    r = np.linalg.norm(p[:, None] - anchors, axis=2)
    fix = solve_cluster_gtsam(anchors, r, x0=p + 0.3)
    np.testing.assert_allclose(fix.positions, p, atol=1e-6)
