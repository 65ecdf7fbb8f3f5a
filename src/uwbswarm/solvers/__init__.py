"""uwbswarm.solvers: per-epoch batched range positioning and the quality of every fix.

Inputs everywhere: anchors (M, 3) in metres and ranges (..., M) (NaN, 0 or negative = missing); outputs a
:class:`FixResult` with the ranges' leading shape. Methods (see :class:`Method` and :func:`solve`):
``lls`` (Zhang et al. Eqs. 1-7), ``anchor-ref`` (the Zhang authors' Code_position), ``wls`` (Eqs. 8-9),
``closed-form`` (constrained two-step WLS), ``gn`` (ML by Levenberg-Marquardt, Xianjia et al. Eq. 2),
``robust`` (IRLS + fault exclusion) and ``auto`` (GN + likelihood-scored fault exclusion with a one-sided
NLOS prior, the default). The per-fix loops are compiled (numba, ``_kernels.py``).
:func:`solve_pose` estimates a rigid body's position and yaw (or full rotation) from several tags.
"""

from __future__ import annotations

from uwbswarm.solvers.dispatch import Method, solve
from uwbswarm.solvers.gauss_newton import range_jacobian, range_residuals, solve_gauss_newton
from uwbswarm.solvers.linear import (
    mask_patterns,
    solve_anchor_ref_lls,
    solve_closed_form,
    solve_lls,
    solve_wls,
)
from uwbswarm.solvers.pose import PoseResult, pose_residuals, solve_pose
from uwbswarm.solvers.result import DEFAULT_SIGMA_M, ILL_CONDITIONED_LIMIT, FixResult, FixStatus
from uwbswarm.solvers.robust import LOSS_CONSTANTS, Loss, loss_weights, solve_robust

__all__ = [
    "DEFAULT_SIGMA_M",
    "ILL_CONDITIONED_LIMIT",
    "LOSS_CONSTANTS",
    "FixResult",
    "FixStatus",
    "Loss",
    "Method",
    "PoseResult",
    "loss_weights",
    "mask_patterns",
    "pose_residuals",
    "range_jacobian",
    "range_residuals",
    "solve",
    "solve_anchor_ref_lls",
    "solve_closed_form",
    "solve_gauss_newton",
    "solve_lls",
    "solve_pose",
    "solve_robust",
    "solve_wls",
]
