"""Formation keeping: how well estimated (or flown) positions hold a planned formation.

For every epoch n, with planned points ``P`` (K, 3) and estimates ``X`` (K, 3) of the UAVs present at both:

* inter-UAV distance errors ``|x_i - x_j| - |p_i - p_j|`` (K, K) and their RMS over pairs;
* shape error: the RMS per-UAV residual after the best rigid alignment of X onto P (rotation and
  translation, no scale; the Kabsch / orthogonal Procrustes solution of ``scipy.spatial.transform.
  Rotation.align_vectors`` on the centred point sets) - what is left once where the formation is and how it
  is turned are taken out;
* centroid error: mean of X minus mean of P (3,);
* minimum separation: the smallest ``|x_i - x_j|``, and near-collision events where a pair is closer than
  ``min_separation``;
* within tolerance: shape error at most ``tolerance``; the share of epochs (or of time, given ``times``)
  spent within it.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy.spatial.transform import Rotation

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import ConfigError, GeometryError

__all__ = ["FormationReport", "formation_report"]


@dataclass(frozen=True, slots=True)
class FormationReport:
    """Formation-keeping figures over N epochs of K UAVs.

    Attributes
    ----------
    times : (N,) float, s (or epoch numbers)
    distance_error : (N, K, K) float, m
        Estimated minus planned inter-UAV distance (NaN on the diagonal and where a UAV is missing).
    distance_rmse : (N,) float, m
    shape_error : (N,) float, m
        RMS residual after the best rigid alignment (NaN with fewer than 3 UAVs present).
    rotation : (N, 3, 3) float
        Rotation of that alignment (estimates -> plan).
    centroid_error : (N, 3) float, m
    min_separation : (N,) float, m
    collisions : (E, 4) float
        Near-collision events: epoch index, UAV i, UAV j (i < j), distance (m) below ``min_separation``.
    within_tolerance : (N,) bool
    time_within_tolerance : float
        Share (0..1) of the time (or epochs) with ``within_tolerance``.
    tolerance, min_separation_threshold : float, m
    """

    times: FloatArray
    distance_error: FloatArray
    distance_rmse: FloatArray
    shape_error: FloatArray
    rotation: FloatArray
    centroid_error: FloatArray
    min_separation: FloatArray
    collisions: FloatArray
    within_tolerance: npt.NDArray[np.bool_]
    time_within_tolerance: float
    tolerance: float
    min_separation_threshold: float

    def to_frame(self) -> pd.DataFrame:
        """One row per epoch: t, distance_rmse_m, shape_error_m, centroid_error_{x,y,z}_m, centroid_error_m,
        min_separation_m, near_collisions, within_tolerance."""
        counts = np.bincount(self.collisions[:, 0].astype(np.int64), minlength=self.times.size)
        return pd.DataFrame(
            {
                "t": self.times,
                "distance_rmse_m": self.distance_rmse,
                "shape_error_m": self.shape_error,
                "centroid_error_x_m": self.centroid_error[:, 0],
                "centroid_error_y_m": self.centroid_error[:, 1],
                "centroid_error_z_m": self.centroid_error[:, 2],
                "centroid_error_m": np.linalg.norm(self.centroid_error, axis=1),
                "min_separation_m": self.min_separation,
                "near_collisions": counts[: self.times.size],
                "within_tolerance": self.within_tolerance,
            }
        )


def _pairwise(x: FloatArray) -> FloatArray:
    d = np.linalg.norm(x[..., :, None, :] - x[..., None, :, :], axis=-1)
    k = x.shape[-2]
    d[..., np.arange(k), np.arange(k)] = np.nan
    return np.asarray(d, dtype=np.float64)


def formation_report(
    planned: npt.ArrayLike,
    estimated: npt.ArrayLike,
    times: npt.ArrayLike | None = None,
    *,
    tolerance: float = 0.5,
    min_separation: float = 1.0,
) -> FormationReport:
    """Formation-keeping figures of estimates against a planned formation.

    Parameters
    ----------
    planned : (N, K, 3) or (K, 3) float, m
        Planned points per epoch (a (K, 3) formation is held for every epoch).
    estimated : (N, K, 3) float, m
        NaN rows for UAVs without an estimate.
    times : (N,) float, s, optional
        Epoch times (default 0..N-1); the time share weights each epoch by its interval.
    tolerance : float, m
        Shape error counted as "within tolerance".
    min_separation : float, m
        Pairs closer than this are near-collision events.

    Returns
    -------
    FormationReport
    """
    x = np.asarray(estimated, dtype=np.float64)
    p = np.asarray(planned, dtype=np.float64)
    if x.ndim != 3 or x.shape[2] != 3:
        raise GeometryError(f"estimated has shape {x.shape}; expected (N, K, 3)")
    if p.shape == x.shape[1:]:
        p = np.broadcast_to(p, x.shape)
    if p.shape != x.shape:
        raise GeometryError(f"planned has shape {p.shape}; expected {x.shape} or {x.shape[1:]}")
    if tolerance <= 0 or min_separation < 0:
        raise ConfigError(f"tolerance must be > 0 and min_separation >= 0; got {tolerance}, {min_separation}")
    n, k, _ = x.shape
    t = np.arange(n, dtype=np.float64) if times is None else np.asarray(times, dtype=np.float64)
    if t.shape != (n,):
        raise GeometryError(f"times have shape {t.shape}; expected ({n},)")
    present = np.all(np.isfinite(x), axis=2) & np.all(np.isfinite(p), axis=2)
    dx, dp = _pairwise(x), _pairwise(p)
    both = present[:, :, None] & present[:, None, :]
    derr = np.where(both, dx - dp, np.nan)
    iu = np.triu_indices(k, 1)
    with np.errstate(invalid="ignore"):
        upper = derr[:, iu[0], iu[1]]
        cnt = np.sum(np.isfinite(upper), axis=1)
        d_rmse = np.where(cnt > 0, np.sqrt(np.nansum(upper**2, axis=1) / np.maximum(cnt, 1)), np.nan)
    shape = np.full(n, np.nan)
    rot = np.tile(np.eye(3), (n, 1, 1))
    cen = np.full((n, 3), np.nan)
    for e in range(n):
        sel = present[e]
        if not np.any(sel):
            continue
        xs, ps = x[e, sel], p[e, sel]
        cen[e] = xs.mean(axis=0) - ps.mean(axis=0)
        if sel.sum() < 3:
            continue
        xc, pc = xs - xs.mean(axis=0), ps - ps.mean(axis=0)
        with warnings.catch_warnings():
            # A collinear formation leaves the roll about its line undefined; the residual is still exact.
            warnings.simplefilter("ignore", UserWarning)
            r_est, _rssd = Rotation.align_vectors(pc, xc)  # rotation taking the estimate onto the plan
        rot[e] = r_est.as_matrix()
        shape[e] = float(np.sqrt(np.mean(np.sum((r_est.apply(xc) - pc) ** 2, axis=1))))
    with np.errstate(invalid="ignore"):
        sep_pairs = np.where(both, dx, np.nan)[:, iu[0], iu[1]]
        low = np.min(np.where(np.isfinite(sep_pairs), sep_pairs, np.inf), axis=1, initial=np.inf)
        min_sep = np.where(np.isfinite(low), low, np.nan)
        close = np.isfinite(sep_pairs) & (sep_pairs < min_separation)
    ev, pair = np.nonzero(close)
    collisions = np.column_stack([ev, iu[0][pair], iu[1][pair], sep_pairs[ev, pair]]).astype(np.float64)
    within = np.isfinite(shape) & (shape <= tolerance)
    if n > 1:
        dt = np.diff(t)
        weights = np.concatenate([dt, dt[-1:]]) if np.all(dt > 0) else np.ones(n)
    else:
        weights = np.ones(n)
    share = float(np.sum(weights * within) / np.sum(weights))
    return FormationReport(
        times=t,
        distance_error=derr,
        distance_rmse=d_rmse,
        shape_error=shape,
        rotation=rot,
        centroid_error=cen,
        min_separation=min_sep,
        collisions=collisions.reshape(-1, 4),
        within_tolerance=within,
        time_within_tolerance=share,
        tolerance=float(tolerance),
        min_separation_threshold=float(min_separation),
    )
