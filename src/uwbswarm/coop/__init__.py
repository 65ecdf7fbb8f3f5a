"""uwbswarm.coop: the joint cluster problem with inter-UAV ranges.

Own sparse Levenberg-Marquardt solver (:func:`solve_cluster`, :func:`solve_cluster_links`,
:func:`solve_cluster_epochs`), a GTSAM factor-graph backend of the same problem (:func:`solve_cluster_gtsam`),
moving anchors on a ground robot (:mod:`uwbswarm.coop.moving`) and formation-keeping metrics
(:mod:`uwbswarm.coop.formation`).
"""

from __future__ import annotations

from uwbswarm.coop._loss import Loss
from uwbswarm.coop.joint import (
    ClusterFix,
    ClusterLinks,
    ClusterStatus,
    CovarianceMode,
    LinearSolver,
    build_links,
    cluster_jacobian,
    cluster_residuals,
    links_from_edges,
    solve_cluster,
    solve_cluster_links,
)

__all__ = [
    "ClusterFix",
    "ClusterLinks",
    "ClusterStatus",
    "CovarianceMode",
    "LinearSolver",
    "Loss",
    "build_links",
    "cluster_jacobian",
    "cluster_residuals",
    "links_from_edges",
    "solve_cluster",
    "solve_cluster_links",
]
