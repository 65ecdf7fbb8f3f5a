"""uwbswarm.coop: the joint cluster problem with inter-UAV ranges.

Own sparse Levenberg-Marquardt solver (:func:`solve_cluster`, :func:`solve_cluster_links`,
:func:`solve_cluster_epochs`), a GTSAM factor-graph backend of the same problem (:func:`solve_cluster_gtsam`),
moving anchors on a ground robot (:mod:`uwbswarm.coop.moving`) and formation-keeping metrics
(:mod:`uwbswarm.coop.formation`).
"""

from __future__ import annotations

from uwbswarm.coop._loss import Loss
from uwbswarm.coop.epochs import ClusterSolution, initial_positions, solve_cluster_epochs
from uwbswarm.coop.factor_graph import solve_cluster_gtsam
from uwbswarm.coop.formation import FormationReport, formation_report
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
from uwbswarm.coop.moving import UgvFix, locate_from_ugv, relative_to_world

__all__ = [
    "ClusterFix",
    "ClusterLinks",
    "ClusterSolution",
    "ClusterStatus",
    "CovarianceMode",
    "FormationReport",
    "LinearSolver",
    "Loss",
    "UgvFix",
    "build_links",
    "cluster_jacobian",
    "cluster_residuals",
    "formation_report",
    "initial_positions",
    "links_from_edges",
    "locate_from_ugv",
    "relative_to_world",
    "solve_cluster",
    "solve_cluster_epochs",
    "solve_cluster_gtsam",
    "solve_cluster_links",
]
