"""Type stub of the lazily loaded package (its names load on first use; see ``__init__.py``)."""

from .links import LinkMeans, link_means
from .network import NetworkCalibration, calibrate_network, network_fisher

__all__ = [
    "LinkMeans",
    "NetworkCalibration",
    "calibrate_network",
    "link_means",
    "network_fisher",
]
