"""Moving anchors on a ground robot (Xianjia et al. 2021): locate a UAV relative to a UGV, then in the world.

The UGV carries M UWB anchors at known body offsets ``b_m`` (M, 3) m (UGV frame). Its pose at epoch n is
``(t_n, R_n)``: position (3,) m and body-to-world rotation (3, 3). In the UGV frame the anchors are fixed,
so the UAV is solved there (relative fix) with the per-epoch solvers: one tag -> position by
:func:`uwbswarm.solvers.solve`; two or more tags at body offsets ``c_j`` on the UAV -> position and yaw
(relative to the UGV) by :func:`uwbswarm.solvers.solve_pose` (4-DoF).

A small UGV's anchors are nearly coplanar, so the relative fix has a mirror image across their plane; the
UAV is taken on the side of the plane normal that points up in the UGV frame (``above=True``, one-tag
fixes; the pose solver starts above the anchors and stays on that side).

World fix: ``p_w = t + R p_r``. With the UGV pose uncertain, covariance ``C_pose`` (6, 6) over
``[delta t (m); delta theta (rad)]`` where ``R <- R exp([delta theta]_x)`` (body-frame perturbation), the
Jacobians are ``dp_w/dp_r = R``, ``dp_w/dt = I``, ``dp_w/d theta = -R [p_r]_x``, so

    C_w = R C_r R^T + G C_pose G^T,   G = [I, -R [p_r]_x].

The world yaw is the yaw of ``R R_rel`` (UGV rotation times the relative rotation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import GeometryError
from uwbswarm.estimate import DEFAULT_SIGMA_M
from uwbswarm.geometry import anchor_frame, is_coplanar
from uwbswarm.solvers import solve, solve_pose

__all__ = ["UgvFix", "locate_from_ugv", "relative_to_world"]


@dataclass(frozen=True, slots=True)
class UgvFix:
    """UAV fixes relative to a UGV and in the world.

    Attributes
    ----------
    positions_ugv : (N, 3) float, m
        UAV (body origin) in the UGV frame.
    covariance_ugv : (N, 3, 3) float, m^2
    yaw_ugv : (N,) float, rad
        UAV heading relative to the UGV (NaN with one tag).
    positions_world : (N, 3) float, m
    covariance_world : (N, 3, 3) float, m^2
        Including the UGV pose uncertainty when it was given.
    yaw_world : (N,) float, rad
    status : (N,) int
        :class:`~uwbswarm.estimate.Status` codes of the relative fixes.
    """

    positions_ugv: FloatArray
    covariance_ugv: FloatArray
    yaw_ugv: FloatArray
    positions_world: FloatArray
    covariance_world: FloatArray
    yaw_world: FloatArray
    status: npt.NDArray[np.int64]


def _skew(v: FloatArray) -> FloatArray:
    """(N, 3) vectors -> (N, 3, 3) cross-product matrices ``[v]_x``."""
    z = np.zeros(v.shape[0])
    return np.stack(
        [
            np.stack([z, -v[:, 2], v[:, 1]], axis=1),
            np.stack([v[:, 2], z, -v[:, 0]], axis=1),
            np.stack([-v[:, 1], v[:, 0], z], axis=1),
        ],
        axis=1,
    )


def relative_to_world(
    positions_ugv: npt.ArrayLike,
    covariance_ugv: npt.ArrayLike,
    ugv_position: npt.ArrayLike,
    ugv_rotation: npt.ArrayLike,
    ugv_covariance: npt.ArrayLike | None = None,
) -> tuple[FloatArray, FloatArray]:
    """World positions (N, 3) and covariances (N, 3, 3) from UGV-frame fixes and the UGV pose.

    Parameters
    ----------
    positions_ugv : (N, 3) float, m
    covariance_ugv : (N, 3, 3) float, m^2
    ugv_position : (N, 3) or (3,) float, m
    ugv_rotation : (N, 3, 3) or (3, 3) float
        Body-to-world rotations.
    ugv_covariance : (N, 6, 6) or (6, 6) float, optional
        Over ``[delta t (m); delta theta (rad)]`` (see the module docstring).
    """
    pr = np.asarray(positions_ugv, dtype=np.float64)
    if pr.ndim != 2 or pr.shape[1] != 3:
        raise GeometryError(f"positions_ugv have shape {pr.shape}; expected (N, 3)")
    n = pr.shape[0]
    cr = np.broadcast_to(np.asarray(covariance_ugv, dtype=np.float64), (n, 3, 3))
    t = np.broadcast_to(np.asarray(ugv_position, dtype=np.float64), (n, 3))
    rot = np.broadcast_to(np.asarray(ugv_rotation, dtype=np.float64), (n, 3, 3))
    pw = t + np.einsum("nij,nj->ni", rot, pr)  # p_w = t + R p_r
    cw = rot @ cr @ np.swapaxes(rot, 1, 2)  # R C_r R^T
    if ugv_covariance is not None:
        cp = np.broadcast_to(np.asarray(ugv_covariance, dtype=np.float64), (n, 6, 6))
        g = np.concatenate([np.broadcast_to(np.eye(3), (n, 3, 3)), -rot @ _skew(pr)], axis=2)  # [I, -R[p_r]x]
        cw = cw + g @ cp @ np.swapaxes(g, 1, 2)  # + G C_pose G^T
    return pw, cw


def _above(anchors: FloatArray, p: FloatArray) -> FloatArray:
    """Mirror fixes below the anchors' plane (coplanar anchors only) to the side its normal points to."""
    frame = anchor_frame(anchors)
    normal = frame.axes[-1]
    h = (p - frame.centroid) @ normal
    return np.asarray(np.where((h < 0)[:, None], p - 2 * h[:, None] * normal, p), dtype=np.float64)


def locate_from_ugv(
    anchor_offsets: npt.ArrayLike,
    ranges: npt.ArrayLike,
    ugv_position: npt.ArrayLike,
    ugv_rotation: npt.ArrayLike,
    *,
    ugv_covariance: npt.ArrayLike | None = None,
    tag_offsets: npt.ArrayLike | None = None,
    sigma: float = DEFAULT_SIGMA_M,
    above: bool = True,
) -> UgvFix:
    """Locate a UAV from ranges to anchors on a UGV.

    Parameters
    ----------
    anchor_offsets : (M, 3) float, m
        Anchor positions in the UGV body frame.
    ranges : (N, M) float, m (one tag) or (N, T, M) float, m (T tags)
    ugv_position : (N, 3) or (3,) float, m
    ugv_rotation : (N, 3, 3) or (3, 3) float
    ugv_covariance : (N, 6, 6) or (6, 6) float, optional
        UGV pose uncertainty (module docstring); None: the pose is known exactly.
    tag_offsets : (T, 3) float, m, optional
        Tag positions in the UAV body frame; required with (N, T, M) ranges, T >= 2 (yaw).
    sigma : float, m
    above : bool
        Resolve the coplanar-anchor mirror ambiguity towards the plane normal (up in the UGV frame).

    Returns
    -------
    UgvFix
    """
    b = np.asarray(anchor_offsets, dtype=np.float64)
    r = np.asarray(ranges, dtype=np.float64)
    if b.ndim != 2 or b.shape[1] != 3:
        raise GeometryError(f"anchor_offsets have shape {b.shape}; expected (M, 3)")
    coplanar = is_coplanar(b)
    n = r.shape[0]
    if r.ndim == 2:
        fix = solve(b, r, method="auto", sigma=sigma)
        pr = np.asarray(fix.positions, dtype=np.float64)
        cr = np.asarray(fix.covariance, dtype=np.float64)
        yaw_r = np.full(n, np.nan)
        rel_rot = None
        status = np.asarray(fix.status, dtype=np.int64)
    elif r.ndim == 3:
        if tag_offsets is None:
            raise GeometryError(
                f"ranges have shape {r.shape} (several tags); tag_offsets (T, 3) are required"
            )
        pose = solve_pose(b, r, tag_offsets, dof=4, sigma=sigma)
        pr = np.asarray(pose.positions, dtype=np.float64)
        cr = np.asarray(pose.covariance[:, :3, :3], dtype=np.float64)
        yaw_r = np.asarray(pose.yaw, dtype=np.float64)
        rel_rot = np.asarray(pose.rotation, dtype=np.float64)
        status = np.asarray(pose.status, dtype=np.int64)
    else:
        raise GeometryError(f"ranges have shape {r.shape}; expected (N, M) or (N, T, M)")
    if above and coplanar and rel_rot is None:
        pr = _above(b, pr)
    pw, cw = relative_to_world(pr, cr, ugv_position, ugv_rotation, ugv_covariance)
    rot = np.broadcast_to(np.asarray(ugv_rotation, dtype=np.float64), (n, 3, 3))
    if rel_rot is None:
        yaw_w = np.full(n, np.nan)
    else:
        ok = np.all(np.isfinite(rel_rot), axis=(1, 2))
        yaw_w = np.full(n, np.nan)
        if np.any(ok):
            world = Rotation.from_matrix(rot[ok] @ rel_rot[ok])
            yaw_w[ok] = world.as_euler("ZYX")[:, 0]
    return UgvFix(pr, cr, yaw_r, pw, cw, yaw_w, status)
