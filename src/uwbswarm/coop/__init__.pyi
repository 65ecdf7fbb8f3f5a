"""Type stub of the lazily loaded package (its names load on first use; see ``__init__.py``)."""

from ._loss import Loss
from .epochs import ClusterSolution, initial_positions, solve_cluster_epochs
from .factor_graph import solve_cluster_gtsam
from .formation import FormationReport, formation_report
from .joint import (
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
from .moving import UgvFix, locate_from_ugv, relative_to_world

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
