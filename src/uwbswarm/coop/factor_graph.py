"""GTSAM backend of the joint cluster problem: the same cost as :func:`uwbswarm.coop.solve_cluster` as a
factor graph, solved by GTSAM's Levenberg-Marquardt.

Graph: one ``Point3`` variable per observable UAV (key ``k``), the anchors and a ``RangeFactor3`` per range
(anchor or inter-UAV), built with :mod:`uwbswarm.solvers.factors`: all factors are GTSAM's own C++ factors,
so linearising the graph never calls back into Python, and GTSAM's robust costs are the same functions of
the whitened residual as ours (:mod:`uwbswarm.solvers.loss`), so both solvers minimise one cost. Marginal
covariances come from ``gtsam.Marginals``.
"""

from __future__ import annotations

import gtsam
import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray
from uwbswarm.coop._loss import DEFAULT_SCALE, Loss
from uwbswarm.coop.joint import ClusterFix, _pack
from uwbswarm.coop.links import ClusterLinks, build_links, cluster_residuals, observable
from uwbswarm.errors import ConfigError, GeometryError
from uwbswarm.estimate import DEFAULT_SIGMA_M
from uwbswarm.solvers.factors import add_anchors, anchor_key, range_noise
from uwbswarm.solvers.loss import IRLS_LOSSES, irls_weights, loss_rho

__all__ = ["add_anchors", "anchor_key", "range_noise", "solve_cluster_gtsam"]


def solve_cluster_gtsam(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    inter_ranges: npt.ArrayLike | None = None,
    *,
    x0: npt.ArrayLike,
    sigma: float | npt.ArrayLike = DEFAULT_SIGMA_M,
    sigma_inter: float | npt.ArrayLike | None = None,
    loss: Loss | str = Loss.L2,
    loss_scale: float | None = None,
    max_iter: int = 100,
) -> ClusterFix:
    """Solve one epoch of the cluster problem with GTSAM (same inputs and result as
    :func:`uwbswarm.coop.solve_cluster`; residuals and weights are reported from our own loss at GTSAM's
    optimum).

    Parameters
    ----------
    anchors : (M, 3) float, m
    ranges : (K, M) float, m
    inter_ranges : (K, K) float, m, optional
    x0 : (K, 3) float, m
    sigma, sigma_inter : float or arrays, m
    loss : {"l2", "huber", "cauchy", "tukey"}
    loss_scale : float, optional
    max_iter : int

    Returns
    -------
    ClusterFix
    """
    lossv = Loss.parse(loss, among=IRLS_LOSSES)
    if max_iter < 1:
        raise ConfigError(f"max_iter is {max_iter}; expected >= 1")
    links = build_links(anchors, ranges, inter_ranges, sigma=sigma, sigma_inter=sigma_inter)
    x = np.array(x0, dtype=np.float64, copy=True)
    if x.shape != (links.n_uav, 3) or not np.all(np.isfinite(x)):
        raise GeometryError(f"x0 has shape {x.shape} or non-finite rows; expected finite ({links.n_uav}, 3)")
    obs = observable(links)
    graph, values = _build_graph(links, x, obs, lossv, loss_scale)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iter)
    params.setRelativeErrorTol(1e-14)
    params.setAbsoluteErrorTol(1e-14)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    result = optimizer.optimize()
    iterations = int(optimizer.iterations())
    cov = np.full((links.n_uav, 3, 3), np.nan)
    marginals = gtsam.Marginals(graph, result) if graph.size() else None
    for k in np.nonzero(obs)[0]:
        x[k] = result.atPoint3(int(k))
        if marginals is not None:
            cov[k] = marginals.marginalCovariance(int(k))
    c = DEFAULT_SCALE[lossv] if loss_scale is None else float(loss_scale)
    u = cluster_residuals(x, links)
    fix = _pack(
        links,
        x,
        u,
        irls_weights(u, lossv, c),
        cov,
        obs,
        iterations,
        iterations < max_iter,
        float(np.sum(loss_rho(u, lossv, c))),
    )
    return fix


def _build_graph(
    links: ClusterLinks, x: FloatArray, obs: npt.NDArray[np.bool_], loss: Loss, loss_scale: float | None
) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for k in np.nonzero(obs)[0]:
        values.insert(int(k), x[k])
    add_anchors(graph, values, links.anchors)
    for k, m, z, s in zip(links.a_uav, links.a_anchor, links.a_range, links.a_sigma, strict=True):
        if obs[k]:
            noise = range_noise(s, loss, loss_scale)
            graph.add(gtsam.RangeFactor3(int(k), anchor_key(int(m)), float(z), noise))
    for i, j, z, s in zip(links.i_uav, links.j_uav, links.i_range, links.i_sigma, strict=True):
        if obs[i] and obs[j]:
            graph.add(gtsam.RangeFactor3(int(i), int(j), float(z), range_noise(s, loss, loss_scale)))
    return graph, values
