"""Type stub of the lazily loaded package (its names load on first use; see ``__init__.py``)."""

from .flight import DEFAULT_PRIOR_SIGMA_M, FlightCalibration, calibrate_flight
from .links import LinkMeans, link_means
from .motion import StaticParts, static_parts
from .network import DelayModel, NetworkCalibration, calibrate_anchors, calibrate_network, network_fisher
from .static import StaticCalibration, calibrate_static

__all__ = [
    "DEFAULT_PRIOR_SIGMA_M",
    "DelayModel",
    "FlightCalibration",
    "LinkMeans",
    "NetworkCalibration",
    "StaticCalibration",
    "StaticParts",
    "calibrate_anchors",
    "calibrate_flight",
    "calibrate_network",
    "calibrate_static",
    "link_means",
    "network_fisher",
    "static_parts",
]
