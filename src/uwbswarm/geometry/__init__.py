"""uwbswarm.geometry: frames, Fisher information, CRLB, DOP and anchor-constellation checks.

Pure geometry with no I/O; imports only :mod:`uwbswarm.errors`.
"""

from __future__ import annotations

from uwbswarm.geometry.anchors import COPLANAR_TOL, AnchorFrame, anchor_frame, is_coplanar
from uwbswarm.geometry.fisher import (
    CrlbResult,
    DopResult,
    NetworkCrlbResult,
    crlb,
    dop,
    fisher_information,
    line_of_sight,
    network_crlb,
    network_fisher_information,
)
from uwbswarm.geometry.frames import enu2geodetic, geodetic2enu
from uwbswarm.geometry.linalg import SigmaLike, cond_sym, eigvals_sym, inv_sym, range_sigma
from uwbswarm.geometry.numdiff import central_difference_jacobian

__all__ = [
    "COPLANAR_TOL",
    "AnchorFrame",
    "CrlbResult",
    "DopResult",
    "NetworkCrlbResult",
    "SigmaLike",
    "anchor_frame",
    "central_difference_jacobian",
    "cond_sym",
    "crlb",
    "dop",
    "eigvals_sym",
    "enu2geodetic",
    "fisher_information",
    "geodetic2enu",
    "inv_sym",
    "is_coplanar",
    "line_of_sight",
    "network_crlb",
    "network_fisher_information",
    "range_sigma",
]
