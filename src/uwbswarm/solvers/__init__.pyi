"""Type stub of the lazily loaded package (its names load on first use; see ``__init__.py``)."""

from .dispatch import solve
from .gauss_newton import range_jacobian, range_residuals, solve_gauss_newton
from .linear import mask_patterns, solve_anchor_ref_lls, solve_closed_form, solve_lls, solve_wls
from .loss import LOSS_CONSTANTS, Loss
from .methods import Method
from .mirror import Side, anchor_plane, resolve_side
from .pose import PoseResult, pose_residuals, solve_pose
from .result import DEFAULT_SIGMA_M, ILL_CONDITIONED_LIMIT, FixResult, FixStatus
from .robust import loss_weights, solve_robust
from .window import latest_in_window, link_intervals

__all__ = [
    "DEFAULT_SIGMA_M",
    "ILL_CONDITIONED_LIMIT",
    "LOSS_CONSTANTS",
    "FixResult",
    "FixStatus",
    "Loss",
    "Method",
    "PoseResult",
    "Side",
    "anchor_plane",
    "latest_in_window",
    "link_intervals",
    "loss_weights",
    "mask_patterns",
    "pose_residuals",
    "range_jacobian",
    "range_residuals",
    "resolve_side",
    "solve",
    "solve_anchor_ref_lls",
    "solve_closed_form",
    "solve_gauss_newton",
    "solve_lls",
    "solve_pose",
    "solve_robust",
    "solve_wls",
]
