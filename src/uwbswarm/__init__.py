"""uwbswarm: UWB cooperative navigation and positioning of UAV clusters.

From LinkTrack bytes (``protocol``, ``device``) and the Zhang et al. 2025 dataset (``io``) to positions of
every UAV in a cluster (``solvers``, ``coop``, ``tracking``) with honest quality figures (``geometry``),
simulation of both reference papers (``ranging``, ``sim``) and analysis (``analysis``).
"""

from __future__ import annotations

from uwbswarm.errors import (
    ConfigError,
    DatasetError,
    DeviceError,
    FrameError,
    GeometryError,
    UwbSwarmError,
)

__version__ = "0.1.0"

__all__ = [
    "ConfigError",
    "DatasetError",
    "DeviceError",
    "FrameError",
    "GeometryError",
    "UwbSwarmError",
    "__version__",
]
