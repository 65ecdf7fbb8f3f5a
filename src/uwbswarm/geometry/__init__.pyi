"""Type stub of the lazily loaded package (its names load on first use; see ``__init__.py``)."""

from .anchors import COPLANAR_TOL, AnchorFrame, anchor_frame, is_coplanar
from .fisher import (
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
from .frames import enu2geodetic, geodetic2enu
from .linalg import SigmaLike, cond_sym, eigvals_sym, inv_sym, range_sigma
from .numdiff import central_difference_jacobian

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
