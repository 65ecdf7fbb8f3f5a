"""Joint cluster solves over many epochs, warm-started, and their starting points.

:func:`initial_positions` gives a start for one epoch: per-UAV fixes from :func:`uwbswarm.solvers.solve`
(robust Gauss-Newton with fault exclusion) for UAVs with at least four anchor ranges; a UAV with fewer
starts at the mean of the located UAVs it has inter-UAV ranges to (nudged upwards by 1 m so that it is
not on top of them), or at the anchors' centroid. :func:`solve_cluster_epochs` solves epoch by epoch,
starting each from the previous epoch's solution where it exists (warm start) and from
:func:`initial_positions` otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray, IntArray
from uwbswarm.coop._loss import Loss
from uwbswarm.coop.joint import CovarianceMode, LinearSolver, solve_cluster
from uwbswarm.errors import GeometryError
from uwbswarm.estimate import DEFAULT_SIGMA_M, Estimates
from uwbswarm.solvers import solve

__all__ = ["ClusterSolution", "initial_positions", "solve_cluster_epochs"]

_NUDGE_M = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True, slots=True)
class ClusterSolution:
    """Joint fixes of K UAVs over N epochs.

    Attributes
    ----------
    positions : (N, K, 3) float, m
    covariance : (N, K, 3, 3) float, m^2
    status : (N, K) int
        :class:`~uwbswarm.estimate.Status` codes (OK, NOT_CONVERGED, INCONSISTENT or UNOBSERVABLE).
    n_anchor, n_inter : (N, K) int
    iterations : (N,) int
    converged : (N,) bool
    """

    positions: FloatArray
    covariance: FloatArray
    status: IntArray
    n_anchor: IntArray
    n_inter: IntArray
    iterations: IntArray
    converged: npt.NDArray[np.bool_]

    def to_estimates(
        self, times: npt.ArrayLike, tag_ids: npt.ArrayLike, key: str = "epoch", method: str = "cooperative"
    ) -> Estimates:
        """The joint fixes as the estimate contract's :class:`~uwbswarm.estimate.Estimates` (ranges used:
        anchor and inter-UAV ranges)."""
        return Estimates(
            key,
            np.asarray(times, dtype=np.float64),
            np.asarray(tag_ids, dtype=np.int64),
            self.positions,
            self.covariance,
            (self.n_anchor + self.n_inter).astype(np.int64),
            self.status.astype(np.int64),
            method=method,
        )


def initial_positions(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    inter_ranges: npt.ArrayLike | None = None,
    *,
    sigma: float = DEFAULT_SIGMA_M,
) -> FloatArray:
    """Starting positions (K, 3) m for one epoch (see the module docstring).

    Parameters
    ----------
    anchors : (M, 3) float, m
    ranges : (K, M) float, m
    inter_ranges : (K, K) float, m, optional
    sigma : float, m
    """
    a = np.asarray(anchors, dtype=np.float64)
    r = np.asarray(ranges, dtype=np.float64)
    if r.ndim != 2 or a.ndim != 2 or r.shape[1] != a.shape[0]:
        raise GeometryError(
            f"ranges have shape {r.shape}; expected (K, {a.shape[0] if a.ndim == 2 else 'M'})"
        )
    x = np.asarray(solve(a, r, method="auto", sigma=sigma).positions, dtype=np.float64).copy()
    located = np.all(np.isfinite(x), axis=1)
    if inter_ranges is not None:
        q = np.asarray(inter_ranges, dtype=np.float64)
        linked = np.isfinite(q) | np.isfinite(q.T)
        for k in np.flatnonzero(~located):
            nb = linked[k] & located
            if np.any(nb):
                x[k] = x[nb].mean(axis=0) + _NUDGE_M
    missing = ~np.all(np.isfinite(x), axis=1)
    x[missing] = a.mean(axis=0)
    return x


def solve_cluster_epochs(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    inter_ranges: npt.ArrayLike | None = None,
    *,
    sigma: float | npt.ArrayLike = DEFAULT_SIGMA_M,
    sigma_inter: float | npt.ArrayLike | None = None,
    loss: Loss | str = Loss.L2,
    max_iter: int = 30,
    covariance: CovarianceMode | str = CovarianceMode.EXACT,
    linear_solver: LinearSolver | str = LinearSolver.AUTO,
    warm_start: bool = True,
    heights: npt.ArrayLike | None = None,
    bias_sigma: tuple[float, npt.ArrayLike] | None = None,
) -> ClusterSolution:
    """Joint solve of every epoch (the ``uwbswarm solve --inter-ranges`` path).

    Parameters
    ----------
    anchors : (M, 3) float, m
    ranges : (N, K, M) float, m
    inter_ranges : (N, K, K) float, m, optional
    sigma : float or (N, K, M) float, m
    sigma_inter : float or (N, K, K) float, m, optional
    loss, max_iter, covariance, linear_solver
        As :func:`uwbswarm.coop.solve_cluster`.
    warm_start : bool
        Start each epoch from the previous solution (UAVs it located), else from :func:`initial_positions`.
    heights : float or (N, K) float, m, optional
        Known heights (``--2d``; NaN: z free), as in :func:`uwbswarm.coop.solve_cluster`.
    bias_sigma : (float, float or (K,) float), m, optional
        Steady range biases' deviations, added to every covariance (:func:`uwbswarm.coop.joint.bias_floor`).

    Returns
    -------
    ClusterSolution
    """
    r = np.asarray(ranges, dtype=np.float64)
    if r.ndim != 3:
        raise GeometryError(f"ranges have shape {r.shape}; expected (N, K, M)")
    n, k, _m = r.shape
    q = None if inter_ranges is None else np.asarray(inter_ranges, dtype=np.float64)
    if q is not None and q.shape != (n, k, k):
        raise GeometryError(f"inter_ranges have shape {q.shape}; expected ({n}, {k}, {k})")
    s = np.broadcast_to(np.asarray(sigma, dtype=np.float64), r.shape)
    si = (
        None if sigma_inter is None else np.broadcast_to(np.asarray(sigma_inter, dtype=np.float64), (n, k, k))
    )
    hz = None if heights is None else np.broadcast_to(np.asarray(heights, dtype=np.float64), (n, k))
    pos = np.full((n, k, 3), np.nan)
    cov = np.full((n, k, 3, 3), np.nan)
    status = np.zeros((n, k), dtype=np.int64)
    na, ni = np.zeros((n, k), dtype=np.int64), np.zeros((n, k), dtype=np.int64)
    its, conv = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=bool)
    prev: FloatArray | None = None
    for e in range(n):
        qe = None if q is None else q[e]
        start = initial_positions(
            anchors,
            r[e],
            qe,
            sigma=float(np.nanmedian(s[e])) if np.any(np.isfinite(s[e])) else DEFAULT_SIGMA_M,
        )
        if warm_start and prev is not None:
            ok = np.all(np.isfinite(prev), axis=1)
            start[ok] = prev[ok]
        fix = solve_cluster(
            anchors,
            r[e],
            qe,
            x0=start,
            sigma=s[e],
            sigma_inter=None if si is None else si[e],
            loss=loss,
            max_iter=max_iter,
            covariance=covariance,
            linear_solver=linear_solver,
            heights=None if hz is None else hz[e],
            bias_sigma=bias_sigma,
        )
        pos[e], cov[e], status[e] = fix.positions, fix.covariance, fix.status
        na[e], ni[e], its[e], conv[e] = fix.n_anchor, fix.n_inter, fix.iterations, fix.converged
        prev = fix.positions
    return ClusterSolution(pos, cov, status, na, ni, its, conv)
