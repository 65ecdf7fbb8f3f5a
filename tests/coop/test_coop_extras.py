"""Formation metrics, moving anchors on a UGV, and the multi-epoch joint solve."""

from __future__ import annotations

import numpy as np
import pytest
from coop_scenes import BOX, cluster, exact_ranges
from scipy.spatial.transform import Rotation

from uwbswarm.coop import (
    ClusterStatus,
    formation_report,
    initial_positions,
    locate_from_ugv,
    relative_to_world,
    solve_cluster_epochs,
)
from uwbswarm.errors import ConfigError, GeometryError
from uwbswarm.geometry import central_difference_jacobian

ATOL_M = 1e-9
UGV_ANCHORS = np.array([[0.6, 0.6, 0.3], [-0.6, 0.6, 0.3], [-0.6, -0.6, 0.3], [0.6, -0.6, 0.35]])


def _yaw(psi: float) -> np.ndarray:
    return Rotation.from_euler("z", psi).as_matrix()


def test_formation_rigid_motion_has_zero_shape_error() -> None:
    rng = np.random.default_rng(1)
    plan = rng.uniform(0, 10, (5, 6, 3))
    rot = Rotation.random(5, random_state=2).as_matrix()
    est = np.einsum("nij,nkj->nki", rot, plan) + np.array([1.0, -2.0, 0.5])
    rep = formation_report(plan, est)
    np.testing.assert_allclose(rep.shape_error, 0.0, atol=1e-9)
    np.testing.assert_allclose(rep.distance_rmse, 0.0, atol=1e-9)
    assert rep.time_within_tolerance == 1.0
    frame = rep.to_frame()
    assert list(frame.columns)[:3] == ["t", "distance_rmse_m", "shape_error_m"] and len(frame) == 5


def test_formation_known_values() -> None:
    plan = np.array([[[0.0, 0, 0], [2.0, 0, 0], [0, 2.0, 0], [2.0, 2.0, 0]]])
    est = plan.copy()
    est[0, 3] += [0.0, 0.0, 0.4]  # one UAV 0.4 m high
    est[0, 1] = [0.5, 0.0, 0.0]  # UAV 1 drifted next to UAV 0
    rep = formation_report(plan, est, min_separation=1.0, tolerance=0.2)
    np.testing.assert_allclose(rep.distance_error[0, 0, 1], -1.5, atol=ATOL_M)
    np.testing.assert_allclose(rep.centroid_error[0], [-1.5 / 4, 0, 0.1], atol=ATOL_M)
    np.testing.assert_allclose(rep.min_separation[0], 0.5, atol=ATOL_M)
    assert rep.collisions.shape == (1, 4) and tuple(rep.collisions[0, :3]) == (0, 0, 1)
    assert rep.shape_error[0] > 0.2 and not rep.within_tolerance[0]


def test_formation_missing_uavs_and_bad_inputs() -> None:
    plan = np.zeros((4, 3))
    plan[:, 0] = np.arange(4)
    est = np.tile(plan, (3, 1, 1))
    est[1, 2] = np.nan
    rep = formation_report(plan, est)
    assert np.isfinite(rep.shape_error).all() and np.isnan(rep.distance_error[1, 2]).all()
    with pytest.raises(GeometryError, match="planned has shape"):
        formation_report(np.zeros((5, 3)), est)
    with pytest.raises(ConfigError, match="tolerance"):
        formation_report(plan, est, tolerance=0.0)


def test_ugv_one_tag_relative_and_world_fix() -> None:
    rng = np.random.default_rng(3)
    n = 40
    uav = np.column_stack([rng.uniform(-4, 4, n), rng.uniform(-4, 4, n), rng.uniform(3, 8, n)])
    t, rot = np.array([5.0, -3.0, 0.0]), _yaw(0.9)
    rel = (uav - t) @ rot  # world -> UGV frame
    r = np.linalg.norm(rel[:, None] - UGV_ANCHORS[None], axis=2)
    fix = locate_from_ugv(UGV_ANCHORS, r, t, rot)
    np.testing.assert_allclose(fix.positions_ugv, rel, atol=1e-6)
    np.testing.assert_allclose(fix.positions_world, uav, atol=1e-6)
    assert np.all(np.isnan(fix.yaw_world))
    pose_cov = np.diag([0.1**2] * 3 + [0.05**2] * 3)
    unsure = locate_from_ugv(UGV_ANCHORS, r, t, rot, ugv_covariance=pose_cov)
    assert np.all(
        np.trace(unsure.covariance_world, axis1=1, axis2=2) > np.trace(fix.covariance_world, axis1=1, axis2=2)
    )


def test_ugv_two_tags_give_yaw() -> None:
    rng = np.random.default_rng(4)
    n = 20
    tags = np.array([[0.25, 0.0, 0.0], [-0.25, 0.0, 0.0]])
    rel = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), rng.uniform(2, 5, n)])
    psi = rng.uniform(-3, 3, n)
    tag_pos = rel[:, None] + np.einsum("nij,tj->nti", _yaw_stack(psi), tags)
    r = np.linalg.norm(tag_pos[:, :, None] - UGV_ANCHORS[None, None], axis=3)
    fix = locate_from_ugv(UGV_ANCHORS, r, np.zeros(3), _yaw(0.4), tag_offsets=tags)
    np.testing.assert_allclose(np.angle(np.exp(1j * (fix.yaw_ugv - psi))), 0.0, atol=1e-6)
    np.testing.assert_allclose(np.angle(np.exp(1j * (fix.yaw_world - psi - 0.4))), 0.0, atol=1e-6)
    with pytest.raises(GeometryError, match="tag_offsets"):
        locate_from_ugv(UGV_ANCHORS, r, np.zeros(3), np.eye(3))


def _yaw_stack(psi: np.ndarray) -> np.ndarray:
    return Rotation.from_euler("z", psi[:, None]).as_matrix()


def test_world_covariance_matches_numerical_jacobian_of_the_pose() -> None:
    pr = np.array([[1.0, 2.0, 5.0]])
    rot = _yaw(0.3)
    cp = np.diag([0.01, 0.02, 0.03, 0.004, 0.005, 0.006])

    def world(v: np.ndarray) -> np.ndarray:
        r_pert = rot @ Rotation.from_rotvec(v[3:]).as_matrix()  # R exp([dtheta]x)
        return v[:3] + r_pert @ pr[0]

    g = central_difference_jacobian(world, np.zeros(6))
    _pw, cw = relative_to_world(pr, np.zeros((1, 3, 3)), np.zeros(3), rot, cp)
    np.testing.assert_allclose(cw[0], g @ cp @ g.T, atol=1e-9)


def test_epochs_warm_start_and_initial_positions() -> None:
    rng = np.random.default_rng(5)
    n, k = 6, 5
    p = cluster(rng, k)
    vel = rng.normal(0, 0.05, (k, 3))
    truth = np.stack([p + e * vel for e in range(n)])
    d = np.stack([exact_ranges(BOX, x)[0] for x in truth])
    q = np.stack([exact_ranges(BOX, x)[1] for x in truth])
    d[:, 0, 3:] = np.nan  # UAV 0: 3 anchors only, located through its neighbours
    x0 = initial_positions(BOX, d[0], q[0])
    assert np.all(np.isfinite(x0))
    sol = solve_cluster_epochs(BOX, d, q)
    np.testing.assert_allclose(sol.positions, truth, atol=1e-6)
    assert np.all(sol.status == ClusterStatus.OK) and sol.converged.all()
    with pytest.raises(GeometryError, match="inter_ranges have shape"):
        solve_cluster_epochs(BOX, d, q[:2])
