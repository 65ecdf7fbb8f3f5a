"""Rigid-body pose from several tags (Xianjia et al. 2021, Eq. 3)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from solver_scenes import BOX, ranges_to

from uwbswarm.errors import GeometryError
from uwbswarm.geometry import central_difference_jacobian
from uwbswarm.solvers import FixStatus, pose_residuals, solve_pose
from uwbswarm.solvers.pose import _jacobian, _rz

EXACT_M = 1e-6
EXACT_RAD = 1e-6
JAC_ATOL = 1e-6
OFFSETS = np.array([[0.4, 0.0, 0.0], [-0.3, 0.3, 0.05], [-0.2, -0.35, -0.05], [0.0, 0.0, 0.2]])


def _scene(seed: int, n: int, dof: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    p = rng.uniform([2, 2, 1], [16, 10, 7], (n, 3))
    if dof == 4:
        rot = _rz(rng.uniform(-np.pi, np.pi, n))
    else:
        rot = Rotation.random(n, random_state=seed % 1000).as_matrix()
    tags = p[:, None, :] + np.einsum("nij,tj->nti", rot, OFFSETS)
    return p, rot, ranges_to(BOX, tags)


@pytest.mark.parametrize("dof", [4, 6])
@given(seed=st.integers(0, 2**31 - 1))
@settings(deadline=None, max_examples=20)
def test_noise_free_pose_recovery(dof: int, seed: int) -> None:
    p, rot, r = _scene(seed, 5, dof)
    res = solve_pose(BOX, r, OFFSETS, dof=dof)
    np.testing.assert_allclose(res.positions, p, atol=EXACT_M)
    np.testing.assert_allclose(res.rotation, rot, atol=EXACT_RAD)
    assert (res.status == FixStatus.OK).all()
    assert res.covariance.shape == (5, dof, dof)


def test_pose_with_noise_and_missing() -> None:
    p, rot, r = _scene(3, 200, 4)
    rng = np.random.default_rng(3)
    r = r + rng.normal(0, 0.05, r.shape)
    r[::7, 0, :4] = np.nan
    res = solve_pose(BOX, r, OFFSETS, dof=4, sigma=0.05)
    err = np.sqrt(np.mean(np.sum((res.positions - p) ** 2, 1)))
    yaw_true = np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    yaw_err = np.angle(np.exp(1j * (res.yaw - yaw_true)))
    assert err < 0.1 and np.sqrt(np.mean(yaw_err**2)) < 0.2
    assert (res.n_used[::7] == 28).all()
    # Honest covariance: normalised position errors have about unit variance.
    z2 = np.einsum(
        "ni,nij,nj->n", res.positions - p, np.linalg.inv(res.covariance[:, :3, :3]), res.positions - p
    )
    assert 1.5 < np.mean(z2) < 5.0


@pytest.mark.parametrize("dof", [4, 6])
def test_pose_jacobian_matches_central_differences(dof: int) -> None:
    p, rot, r = _scene(4, 3, dof)
    psi = np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    _, jac = _jacobian(BOX, OFFSETS, p, rot, psi if dof == 4 else None, dof)

    def res_of(theta: np.ndarray) -> np.ndarray:
        if dof == 4:
            rr = _rz(theta[..., 3])
        else:
            rr = (
                Rotation.from_rotvec(theta[..., 3:].reshape(-1, 3))
                .as_matrix()
                .reshape(*theta.shape[:-1], 3, 3)
            )
            rr = rr @ rot
        return pose_residuals(BOX, r, OFFSETS, theta[..., :3], rr).reshape(*theta.shape[:-1], -1)

    theta = np.concatenate([p, psi[:, None]] if dof == 4 else [p, np.zeros((3, 3))], axis=1)
    num = central_difference_jacobian(res_of, theta)
    np.testing.assert_allclose(jac.reshape(3, -1, dof), num, atol=JAC_ATOL)


def test_pose_too_few_and_bad_inputs() -> None:
    _, _, r = _scene(5, 2, 6)
    r[0, 1:] = np.nan  # a single tag with ranges: no rotation
    res = solve_pose(BOX, r, OFFSETS, dof=6)
    assert res.status[0] == FixStatus.TOO_FEW_RANGES and np.isnan(res.positions[0]).all()
    assert res.status[1] == FixStatus.OK
    with pytest.raises(GeometryError, match="dof"):
        solve_pose(BOX, r, OFFSETS, dof=5)
    with pytest.raises(GeometryError, match="ranges"):
        solve_pose(BOX, r[:, :2], OFFSETS)
    with pytest.raises(GeometryError, match="body_offsets"):
        solve_pose(BOX, r, OFFSETS[:1])
