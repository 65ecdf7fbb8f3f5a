"""Smoothing of a whole cluster over time as a GTSAM factor graph (batch Levenberg-Marquardt or ISAM2).

Variables: position ``p[n, k]`` and velocity ``v[n, k]`` (``Point3`` each) of UAV k at epoch n. Factors:

* anchor ranges: ``RangeFactor3`` between ``p[n, k]`` and the anchor, a variable pinned by a
  ``NonlinearEqualityPoint3`` (:mod:`uwbswarm.solvers.factors`);
* inter-UAV ranges: ``RangeFactor3`` between ``p[n, i]`` and ``p[n, j]``;
* the constant-velocity motion prior between epochs, a 6-D factor on ``(p[n], v[n], p[n+1], v[n+1])`` with
  error ``e = [p[n+1] - p[n] - dt v[n]; v[n+1] - v[n]]`` and covariance ``Q(dt)``
  (:func:`uwbswarm.tracking.models.cv_process_noise`); its Jacobians are the constant blocks
  ``de/dp[n] = [-I; 0]``, ``de/dv[n] = [-dt I; -I]``, ``de/dp[n+1] = [I; 0]``, ``de/dv[n+1] = [0; I]``;
* a weak prior on every UAV's first velocity (``velocity_sigma0``) so that a UAV seen at one epoch only
  still has a determined velocity.

Range factors are robust when ``loss`` is not ``l2`` (GTSAM m-estimators, with the names and constants
of ``uwbswarm.solvers``). On a linear-Gaussian problem the batch solution equals the RTS smoother's.
"""

from __future__ import annotations

from collections.abc import Callable

import gtsam
import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray
from uwbswarm.choice import Choice
from uwbswarm.errors import ConfigError
from uwbswarm.estimate import DEFAULT_SIGMA_M
from uwbswarm.solvers.factors import add_anchors, anchor_key, range_noise
from uwbswarm.tracking.models import DEFAULT_Q, STATE_DIM, cv_process_noise
from uwbswarm.tracking.track import TrackResult, _shapes, rts_smooth, run_ekf

__all__ = ["SmootherMode", "cv_factor", "smooth_gtsam"]

#: What GTSAM passes to a custom error function: a list to fill with Jacobians, or None.
Jacobians = list[FloatArray] | None


class SmootherMode(Choice):
    """``batch``: one LM solve of the whole graph; ``isam2``: incremental, epoch by epoch."""

    __label__ = "smoother mode"

    BATCH = "batch"
    ISAM2 = "isam2"


def _pkey(n: int, k: int) -> int:
    return int(gtsam.symbol("p", n * 10_000 + k))


def _vkey(n: int, k: int) -> int:
    return int(gtsam.symbol("v", n * 10_000 + k))


def _cv_error(dt: float) -> Callable[[gtsam.CustomFactor, gtsam.Values, Jacobians], FloatArray]:
    eye, zero = np.eye(3), np.zeros((3, 3))

    def error(
        this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list[FloatArray] | None
    ) -> FloatArray:
        keys = this.keys()
        p0, v0 = values.atPoint3(keys[0]), values.atPoint3(keys[1])
        p1, v1 = values.atPoint3(keys[2]), values.atPoint3(keys[3])
        if jacobians is not None:
            jacobians[0] = np.vstack([-eye, zero])  # de/dp[n]
            jacobians[1] = np.vstack([-dt * eye, -eye])  # de/dv[n]
            jacobians[2] = np.vstack([eye, zero])  # de/dp[n+1]
            jacobians[3] = np.vstack([zero, eye])  # de/dv[n+1]
        return np.concatenate([p1 - p0 - dt * v0, v1 - v0])

    return error


def cv_factor(n: int, k: int, dt: float, q: float) -> gtsam.CustomFactor:
    """Constant-velocity factor of UAV ``k`` between epochs ``n`` and ``n + 1`` (``dt`` s, PSD ``q``)."""
    # A zero dt (two epochs at one time) would make Q singular; a tiny floor keeps the factor finite.
    noise = gtsam.noiseModel.Gaussian.Covariance(cv_process_noise(max(dt, 1e-6), q))
    keys = [_pkey(n, k), _vkey(n, k), _pkey(n + 1, k), _vkey(n + 1, k)]
    return gtsam.CustomFactor(noise, keys, _cv_error(dt))


def smooth_gtsam(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    times: npt.ArrayLike,
    inter_ranges: npt.ArrayLike | None = None,
    *,
    sigma: float | npt.ArrayLike = DEFAULT_SIGMA_M,
    sigma_inter: float = DEFAULT_SIGMA_M,
    q: float = DEFAULT_Q,
    loss: str = "l2",
    loss_scale: float | None = None,
    mode: SmootherMode | str = SmootherMode.BATCH,
    x_init: npt.ArrayLike | None = None,
    velocity_sigma0: float = 10.0,
    max_iter: int = 50,
    covariance: bool = True,
) -> TrackResult:
    """Smooth K UAVs over N epochs with a GTSAM factor graph.

    Parameters
    ----------
    anchors : (M, 3) float, m
    ranges : (N, K, M) or (N, M) float, m
    times : (N,) float, s
    inter_ranges : (N, K, K) float, m, optional
        Each finite pair (i < j, or (j, i) where (i, j) is missing) is one range factor.
    sigma : float or (N, K, M) float, m
    sigma_inter : float, m
    q : float, m^2/s^3
    loss : {"l2", "huber", "cauchy", "tukey"}
    loss_scale : float, optional
    mode : {"batch", "isam2"}
    x_init : (N, K, 3) float, m, optional
        Initial positions (default: each UAV's first per-epoch fix held constant).
    velocity_sigma0 : float, m/s
        Prior on every UAV's first velocity (zero mean).
    max_iter : int
        LM iterations (batch mode).
    covariance : bool
        Compute marginal covariances (NaN otherwise; the costly part for long runs).

    Returns
    -------
    TrackResult
        ``method`` is ``"gtsam-batch"`` or ``"gtsam-isam2"``; NIS fields are NaN / False (no filter ran).
    """
    smode = SmootherMode.parse(mode)
    a, r, t, qq = _shapes(anchors, ranges, times, inter_ranges)
    n, k, m = r.shape
    s = np.broadcast_to(np.asarray(sigma, dtype=np.float64), r.shape)
    if x_init is None:
        # Start from the EKF + RTS track: close to the optimum, so LM needs few iterations.
        start = rts_smooth(
            run_ekf(a, r, t, qq, sigma=s, sigma_inter=sigma_inter, q=q, robust=str(loss).lower() != "l2")
        )
        xi, vel = start.positions.copy(), start.velocities.copy()
    else:
        xi = np.asarray(x_init, dtype=np.float64)
        if xi.shape != (n, k, 3) or not np.all(np.isfinite(xi)):
            raise ConfigError(f"x_init has shape {xi.shape}; expected finite ({n}, {k}, 3)")
        vel = np.zeros((n, k, 3))
        if n > 1 and np.all(np.diff(t) > 0):
            vel = np.gradient(xi, t, axis=0)
    v_prior = gtsam.noiseModel.Isotropic.Sigma(3, velocity_sigma0)

    def epoch_factors(e: int) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        g, vals = gtsam.NonlinearFactorGraph(), gtsam.Values()
        if e == 0:
            add_anchors(g, vals, a)
        for u in range(k):
            vals.insert(_pkey(e, u), xi[e, u])
            vals.insert(_vkey(e, u), vel[e, u])
            if e == 0:
                g.add(gtsam.PriorFactorPoint3(_vkey(0, u), np.zeros(3), v_prior))
            else:
                g.add(cv_factor(e - 1, u, float(t[e] - t[e - 1]), q))
            for j in np.flatnonzero(np.isfinite(r[e, u]) & (r[e, u] > 0)):
                noise = range_noise(float(s[e, u, j]), loss, loss_scale)
                g.add(gtsam.RangeFactor3(_pkey(e, u), anchor_key(int(j)), float(r[e, u, j]), noise))
        if qq is not None:
            for i, j in zip(*np.nonzero(np.isfinite(qq[e]) & (qq[e] > 0)), strict=True):
                noise = range_noise(sigma_inter, loss, loss_scale)
                g.add(gtsam.RangeFactor3(_pkey(e, int(i)), _pkey(e, int(j)), float(qq[e, i, j]), noise))
        return g, vals

    if smode is SmootherMode.BATCH:
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        for e in range(n):
            g, vals = epoch_factors(e)
            graph.push_back(g)
            values.insert(vals)
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(max_iter)
        params.setRelativeErrorTol(1e-10)
        params.setAbsoluteErrorTol(1e-10)
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
        marg = gtsam.Marginals(graph, result) if covariance else None
    else:
        isam = gtsam.ISAM2(gtsam.ISAM2Params())
        for e in range(n):
            if e > 0 and x_init is None:
                # New variables start from the prediction of the current estimate, not from the batch start.
                dt = float(t[e] - t[e - 1])
                for u in range(k):
                    p_prev = isam.calculateEstimatePoint3(_pkey(e - 1, u))
                    v_prev = isam.calculateEstimatePoint3(_vkey(e - 1, u))
                    xi[e, u], vel[e, u] = p_prev + dt * v_prev, v_prev
            g, vals = epoch_factors(e)
            isam.update(g, vals)
        for _ in range(2):  # a few extra relinearisation sweeps at the end
            isam.update()
        result = isam.calculateEstimate()
        marg = None
    pos, velo = np.empty((n, k, 3)), np.empty((n, k, 3))
    cov = np.full((n, k, STATE_DIM, STATE_DIM), np.nan)
    for e in range(n):
        for u in range(k):
            pos[e, u] = result.atPoint3(_pkey(e, u))
            velo[e, u] = result.atPoint3(_vkey(e, u))
            if marg is not None:
                keys = gtsam.KeyVector([_pkey(e, u), _vkey(e, u)])
                cov[e, u] = marg.jointMarginalCovariance(keys).fullMatrix()
            elif smode is SmootherMode.ISAM2 and covariance:
                cov[e, u, :3, :3] = isam.marginalCovariance(_pkey(e, u))
                cov[e, u, 3:, 3:] = isam.marginalCovariance(_vkey(e, u))
    return TrackResult(
        times=t,
        positions=pos,
        velocities=velo,
        covariance=cov,
        nis_anchor=np.full((n, k, m), np.nan),
        accepted_anchor=np.zeros((n, k, m), dtype=bool),
        nis_inter=np.full((n, k, k), np.nan),
        accepted_inter=np.zeros((n, k, k), dtype=bool),
        method=f"gtsam-{smode.value}",
    )
