"""Rigid-body poses in the pipeline: several tags on one body with known offsets (Xianjia et al. 2021, Eq. 3).

Two ways, as the positions are:

* per fix (snapshots or time windows): :func:`uwbswarm.solvers.solve_pose` on all the body's ranges at once,
  position and yaw (``dof=4``, a level body) or the full rotation (``dof=6``);
* tracked: each tag is tracked range by range, then at every output time the body offsets are fitted to the
  tracked tag positions (weighted Kabsch, weights the inverse trace of each tag's covariance).

Both return an :class:`uwbswarm.estimate.Estimates` keyed by body id, with the orientation as a quaternion;
a pose that did not converge keeps its NOT_CONVERGED status.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uwbswarm.arrays import FloatArray, IntArray
from uwbswarm.errors import ConfigError
from uwbswarm.estimate import Estimates, Status

__all__ = ["Body", "poses_from_ranges", "poses_from_tracks"]


@dataclass(frozen=True, slots=True)
class Body:
    """A rigid body: its id, the ids of its tags and their offsets in the body frame (T, 3) m."""

    body_id: int
    tag_ids: IntArray
    offsets: FloatArray

    def __post_init__(self) -> None:
        if self.offsets.shape != (len(self.tag_ids), 3) or len(self.tag_ids) < 2:
            raise ConfigError(
                f"body {self.body_id}: {len(self.tag_ids)} tags with offsets of shape {self.offsets.shape}; "
                "expected at least 2 tags, one (x, y, z) offset each"
            )


def _columns(tags: IntArray, body: Body) -> IntArray:
    idx = np.searchsorted(tags, body.tag_ids)
    missing = (idx >= len(tags)) | (tags[np.clip(idx, 0, len(tags) - 1)] != body.tag_ids)
    if missing.any():
        raise ConfigError(
            f"body {body.body_id}: tag_id {body.tag_ids[missing].tolist()} has no ranges "
            f"(tags with ranges: {tags.tolist()})"
        )
    return idx.astype(np.int64)


def _quaternions(rot: FloatArray) -> FloatArray:
    from scipy.spatial.transform import Rotation

    q = np.full((len(rot), 4), np.nan)
    ok = np.isfinite(rot).all(axis=(1, 2))
    if ok.any():
        q[ok] = Rotation.from_matrix(rot[ok]).as_quat()  # x, y, z, w
    return q


def poses_from_ranges(
    key: str,
    times: FloatArray,
    anchors: FloatArray,
    ranges: FloatArray,
    tags: IntArray,
    bodies: list[Body],
    dof: int,
    sigma: float,
) -> Estimates:
    """Per-fix poses of every body from dense ranges (N, K, M) of the tags ``tags`` (K,)."""
    from uwbswarm.solvers import solve_pose

    n, nb = len(times), len(bodies)
    pos = np.full((n, nb, 3), np.nan)
    cov = np.full((n, nb, 3, 3), np.nan)
    quat = np.full((n, nb, 4), np.nan)
    used = np.zeros((n, nb), np.int64)
    status = np.full((n, nb), int(Status.TOO_FEW_RANGES), np.int64)
    for j, body in enumerate(bodies):
        res = solve_pose(anchors, ranges[:, _columns(tags, body)], body.offsets, dof=dof, sigma=sigma)
        pos[:, j], cov[:, j] = res.positions, res.covariance[:, :3, :3]
        quat[:, j] = _quaternions(res.rotation)
        used[:, j], status[:, j] = res.n_used, res.status
    ids = np.array([b.body_id for b in bodies], dtype=np.int64)
    return Estimates(key, times, ids, pos, cov, used, status, None, None, f"pose-{dof}dof", quat)


def poses_from_tracks(est: Estimates, bodies: list[Body], dof: int) -> Estimates:
    """Poses fitted to tracked tag positions at every output time (see the module docstring)."""
    from scipy.spatial.transform import Rotation

    n, nb = len(est.times), len(bodies)
    pos = np.full((n, nb, 3), np.nan)
    cov = np.full((n, nb, 3, 3), np.nan)
    vel = np.full((n, nb, 3), np.nan)
    quat = np.full((n, nb, 4), np.nan)
    used = np.zeros((n, nb), np.int64)
    status = np.full((n, nb), int(Status.TOO_FEW_RANGES), np.int64)
    need = 2 if dof == 4 else 3
    for j, body in enumerate(bodies):
        cols = _columns(est.tag_ids, body)
        q, c, st = est.positions[:, cols], est.covariance[:, cols], est.status[:, cols]
        for i in range(n):
            have = np.isfinite(q[i]).all(axis=1) & np.isfinite(c[i]).all(axis=(1, 2))
            if have.sum() < need:
                continue
            w = 1.0 / np.trace(c[i, have], axis1=1, axis2=2)
            w = w / w.sum()
            qc = q[i, have] - w @ q[i, have]
            b = body.offsets[have]
            bc = b - w @ b
            if dof == 4:  # yaw only: 2-D Procrustes in the horizontal plane
                cross = np.sum(w * (bc[:, 0] * qc[:, 1] - bc[:, 1] * qc[:, 0]))
                dot = np.sum(w * (bc[:, 0] * qc[:, 0] + bc[:, 1] * qc[:, 1]))
                rot = Rotation.from_euler("z", np.arctan2(cross, dot))
            else:
                rot = Rotation.align_vectors(qc, bc, weights=w)[0]
            pos[i, j] = w @ q[i, have] - rot.apply(w @ b)
            cov[i, j] = np.einsum("t,tij->ij", w**2, c[i, have])  # the weighted mean's covariance
            quat[i, j] = rot.as_quat()
            used[i, j] = int(est.n_ranges[i, cols][have].sum())
            bad = st[i][have][st[i][have] != Status.OK]
            status[i, j] = int(bad[0]) if len(bad) else int(Status.OK)
            if est.velocities is not None:
                vel[i, j] = w @ est.velocities[i, cols][have]
    ids = np.array([b.body_id for b in bodies], dtype=np.int64)
    velocities = vel if est.velocities is not None else None
    return Estimates(est.key, est.times, ids, pos, cov, used, status, velocities, est.channel,
                     f"pose-{est.method}", quat)  # fmt: skip
