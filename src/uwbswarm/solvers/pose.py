"""Rigid-body pose from several tags with known body offsets (Xianjia et al. 2021, Eq. 3).

Tag t sits at ``q_t = p + R b_t`` (body offset ``b_t``). With ranges ``d_tm`` from tag t to anchor m:

    F(p, R) = sum_t sum_m w_tm (d_tm - |p + R b_t - a_m|)^2

* ``dof=4``: ``R = Rz(psi)`` (level body: position + yaw), unknowns ``[p, psi]``;
* ``dof=6``: full rotation, updated on SO(3) as ``R <- exp([delta]_x) R`` with unknowns ``[p, delta]``.

Jacobian of the residual ``r_tm`` (``u_tm`` the unit vector from anchor m to tag t, ``c_t = R b_t``):

    dr/dp     = -u^T
    dr/dpsi   = -u^T (dRz/dpsi) b_t           (4-DoF)
    dr/ddelta = -u^T (-[c_t]_x) = (u x c_t)^T  (6-DoF)

Start: each tag's LLS fix, then the best rigid fit of the body offsets to them (2-D Procrustes for the yaw,
Kabsch through scipy's ``Rotation.align_vectors`` for 6-DoF), then Levenberg-Marquardt as in
:mod:`uwbswarm.solvers.gauss_newton`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import GeometryError
from uwbswarm.geometry import SigmaLike, range_sigma
from uwbswarm.solvers.linear import solve_lls
from uwbswarm.solvers.result import DEFAULT_SIGMA_M, FixStatus

__all__ = ["PoseResult", "pose_residuals", "solve_pose"]


@dataclass(frozen=True, slots=True)
class PoseResult:
    """Rigid-body poses, batched over the leading axes of the ranges.

    Attributes
    ----------
    positions : (..., 3) float64, m
        Body origin.
    rotation : (..., 3, 3) float64
        Body-to-world rotation.
    yaw : (...,) float64, rad
        Heading (rotation about z, from ``rotation``).
    covariance : (..., dof, dof) float64
        ``(J^T W J)^{-1}`` over ``[p (m), psi (rad)]`` or ``[p (m), delta (rad)]``.
    tag_positions : (..., T, 3) float64, m
    residuals : (..., T, M) float64, m
        NaN where missing.
    n_used : (...,) int64
    iterations : (...,) int64
    converged : (...,) bool
    status : (...,) int64
        :class:`~uwbswarm.estimate.Status` codes.
    cost : (...,) float64
        ``sum(residual^2 / sigma^2)``.
    dof : int
    """

    positions: FloatArray
    rotation: FloatArray
    yaw: FloatArray
    covariance: FloatArray
    tag_positions: FloatArray
    residuals: FloatArray
    n_used: npt.NDArray[np.int64]
    iterations: npt.NDArray[np.int64]
    converged: npt.NDArray[np.bool_]
    status: npt.NDArray[np.int64]
    cost: FloatArray
    dof: int


def _rz(psi: FloatArray) -> FloatArray:
    c, s = np.cos(psi), np.sin(psi)
    z, o = np.zeros_like(psi), np.ones_like(psi)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def pose_residuals(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    body_offsets: npt.ArrayLike,
    p: npt.ArrayLike,
    rotation: npt.ArrayLike,
) -> FloatArray:
    """Residuals ``d_tm - |p + R b_t - a_m|``.

    Parameters
    ----------
    anchors : (M, 3); ranges : (..., T, M); body_offsets : (T, 3); p : (..., 3); rotation : (..., 3, 3)

    Returns
    -------
    (..., T, M) float64, m
    """
    a = np.asarray(anchors, dtype=np.float64)
    q = np.asarray(p)[..., None, :] + np.einsum(
        "...ij,tj->...ti", np.asarray(rotation), np.asarray(body_offsets)
    )
    out = np.asarray(ranges, dtype=np.float64) - np.linalg.norm(q[..., None, :] - a, axis=-1)
    return np.asarray(out, dtype=np.float64)


def _jacobian(
    a: FloatArray, b: FloatArray, p: FloatArray, rot: FloatArray, psi: FloatArray | None, dof: int
) -> tuple[FloatArray, FloatArray]:
    """Predicted distances (B, T, M) and residual Jacobian (B, T, M, dof)."""
    c = np.einsum("bij,tj->bti", rot, b)  # R b_t
    q = p[:, None, :] + c
    diff = q[:, :, None, :] - a  # (B, T, M, 3)
    dist = np.linalg.norm(diff, axis=-1)
    u = diff / np.maximum(dist, 1e-9)[..., None]
    jac = np.empty((*dist.shape, dof))
    jac[..., :3] = -u
    if dof == 4:
        ang = np.zeros(len(p)) if psi is None else psi
        cs, sn = np.cos(ang)[:, None], np.sin(ang)[:, None]
        dq = np.stack(
            [-sn * b[:, 0] - cs * b[:, 1], cs * b[:, 0] - sn * b[:, 1], np.zeros_like(cs * b[:, 0])], -1
        )
        jac[..., 3] = -np.einsum("btmi,bti->btm", u, dq)
    else:
        jac[..., 3:] = np.cross(u, c[:, :, None, :])
    return dist, jac


def solve_pose(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    body_offsets: npt.ArrayLike,
    dof: int = 4,
    sigma: SigmaLike | None = None,
    max_iter: int = 30,
    tol: float = 1e-9,
) -> PoseResult:
    """Pose of a rigid body carrying T tags from their ranges to M anchors.

    Parameters
    ----------
    anchors : (M, 3) float, m
    ranges : (..., T, M) float, m
        NaN, 0 and negative values are missing.
    body_offsets : (T, 3) float, m
        Tag positions in the body frame.
    dof : {4, 6}
        4: position + yaw (level body); 6: position + full rotation.
    sigma : float, array_like or callable sigma(d), m, optional
        Default 0.1 m.
    max_iter : int
    tol : float
        Norm of the parameter step (m and rad) at which a pose counts as converged.

    Returns
    -------
    PoseResult
        TOO_FEW_RANGES with NaN where fewer than ``dof`` ranges (4-DoF: also fewer than 2 tags with ranges;
        6-DoF: fewer than 3) are present.
    """
    if dof not in (4, 6):
        raise GeometryError(f"dof must be 4 or 6; got {dof!r}")
    a = np.asarray(anchors, dtype=np.float64)
    b = np.asarray(body_offsets, dtype=np.float64)
    r = np.asarray(ranges, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or len(a) == 0:
        raise GeometryError(f"anchors have shape {a.shape}; expected (M, 3)")
    if b.ndim != 2 or b.shape[1] != 3 or len(b) < 2:
        raise GeometryError(f"body_offsets have shape {b.shape}; expected (T, 3) with T >= 2")
    t_count, m = b.shape[0], a.shape[0]
    if r.ndim < 2 or r.shape[-2:] != (t_count, m):
        raise GeometryError(f"ranges have shape {r.shape}; expected (..., {t_count}, {m})")
    lead = r.shape[:-2]
    d = r.reshape(-1, t_count, m)
    nb = d.shape[0]
    s = range_sigma(DEFAULT_SIGMA_M if sigma is None else sigma, d)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(d) & (d > 0.0) & np.isfinite(s)
    w = np.where(valid, 1.0 / np.where(valid, s, 1.0) ** 2, 0.0)
    d0 = np.where(valid, d, 0.0)
    # Start: per-tag LLS fixes and a rigid fit of the offsets to them.
    tag_fix = solve_lls(a, np.where(valid, d, np.nan)).positions  # (B, T, 3)
    have: npt.NDArray[np.bool_] = np.asarray(np.isfinite(tag_fix).all(axis=-1), dtype=bool)
    need_tags = 2 if dof == 4 else 3
    enough = (have.sum(axis=1) >= need_tags) & (valid.sum(axis=(1, 2)) >= dof)
    p = np.full((nb, 3), np.nan)
    rot = np.tile(np.eye(3), (nb, 1, 1))
    psi = np.zeros(nb)
    for i in np.flatnonzero(enough):  # rigid fits are tiny SVDs; one per pose
        fx, bb = tag_fix[i, have[i]], b[have[i]]
        fc, bc = fx - fx.mean(0), bb - bb.mean(0)
        if dof == 4:
            cross = np.sum(bc[:, 0] * fc[:, 1] - bc[:, 1] * fc[:, 0])
            dot = np.sum(bc[:, 0] * fc[:, 0] + bc[:, 1] * fc[:, 1])
            psi[i] = np.arctan2(cross, dot)
            rot[i] = _rz(np.array(psi[i]))
        else:
            rot[i] = Rotation.align_vectors(fc, bc)[0].as_matrix()
        p[i] = fx.mean(0) - rot[i] @ bb.mean(0)
    iters = np.zeros(nb, dtype=np.int64)
    conv = np.zeros(nb, dtype=bool)
    act = np.flatnonzero(enough)
    lam = np.full(len(act), 1e-4)

    def cost_of(dist: FloatArray, rows: npt.NDArray[np.int64]) -> FloatArray:
        res = np.where(valid[rows], d0[rows] - dist, 0.0)
        return np.asarray(np.einsum("btm,btm->b", w[rows] * res, res), dtype=np.float64)

    dist, jac = _jacobian(a, b, p[act], rot[act], psi[act], dof)
    cost = cost_of(dist, act)
    for _ in range(max_iter):
        if len(act) == 0:
            break
        res = np.where(valid[act], d0[act] - dist, 0.0)
        jw = jac * w[act][..., None]
        info = np.einsum("btmi,btmj->bij", jw, jac)
        grad = np.einsum("btmi,btm->bi", jw, res)
        damped = info + lam[:, None, None] * info * np.eye(dof)
        step = -np.linalg.solve(damped + 1e-15 * np.eye(dof), grad[..., None])[..., 0]
        pt = p[act] + step[:, :3]
        if dof == 4:
            psit = psi[act] + step[:, 3]
            rott = _rz(psit)
        else:
            psit = psi[act]
            rott = Rotation.from_rotvec(step[:, 3:]).as_matrix() @ rot[act]
        dist_t, jac_t = _jacobian(a, b, pt, rott, psit, dof)
        cost_t = cost_of(dist_t, act)
        ok = cost_t < cost
        done = (np.linalg.norm(step, axis=1) < tol) | (lam > 1e8)
        iters[act] += 1
        p[act] = np.where(ok[:, None], pt, p[act])
        rot[act] = np.where(ok[:, None, None], rott, rot[act])
        psi[act] = np.where(ok, psit, psi[act])
        dist = np.where(ok[:, None, None], dist_t, dist)
        jac = np.where(ok[:, None, None, None], jac_t, jac)
        cost = np.where(ok, cost_t, cost)
        lam = np.where(ok, np.maximum(lam * 0.1, 1e-12), lam * 10.0)
        conv[act] = done
        keep = ~done
        act, dist, jac, cost, lam = act[keep], dist[keep], jac[keep], cost[keep], lam[keep]
    # Final quality at the solution.
    ok_rows = np.flatnonzero(enough)
    cov = np.full((nb, dof, dof), np.nan)
    res_out = np.full((nb, t_count, m), np.nan)
    cost_out = np.full(nb, np.nan)
    if len(ok_rows):
        dist_f, jac_f = _jacobian(a, b, p[ok_rows], rot[ok_rows], psi[ok_rows], dof)
        jw = jac_f * w[ok_rows][..., None]
        info = np.einsum("btmi,btmj->bij", jw, jac_f)
        cov[ok_rows] = np.linalg.pinv(info, hermitian=True)
        res_out[ok_rows] = np.where(valid[ok_rows], d0[ok_rows] - dist_f, np.nan)
        cost_out[ok_rows] = cost_of(dist_f, ok_rows)
    status = np.where(enough, np.where(conv, FixStatus.OK, FixStatus.NOT_CONVERGED), FixStatus.TOO_FEW_RANGES)
    yaw = np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    rot[~enough] = np.nan
    yaw[~enough] = np.nan
    tags = p[:, None, :] + np.einsum("bij,tj->bti", rot, b)
    return PoseResult(
        positions=p.reshape(*lead, 3),
        rotation=rot.reshape(*lead, 3, 3),
        yaw=yaw.reshape(lead),
        covariance=cov.reshape(*lead, dof, dof),
        tag_positions=tags.reshape(*lead, t_count, 3),
        residuals=res_out.reshape(*lead, t_count, m),
        n_used=valid.sum(axis=(1, 2)).astype(np.int64).reshape(lead),
        iterations=iters.reshape(lead),
        converged=conv.reshape(lead),
        status=status.astype(np.int64).reshape(lead),
        cost=cost_out.reshape(lead),
        dof=dof,
    )
