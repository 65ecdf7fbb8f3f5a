"""uwbswarm: UWB cooperative navigation and positioning of UAV clusters.

From LinkTrack bytes (``protocol``, ``device``) and the Zhang et al. 2025 dataset (``io``) to positions of
every UAV in a cluster (``solvers``, ``coop``, ``tracking``) with honest quality figures (``geometry``),
simulation of both reference papers (``ranging``, ``sim``) and analysis (``analysis``).
"""

from __future__ import annotations

import os
import tempfile

from uwbswarm.errors import (
    ConfigError,
    DatasetError,
    DeviceError,
    FrameError,
    GeometryError,
    UwbSwarmError,
)

__version__ = "0.1.0"


def _numba_cache_dir() -> None:
    """Where the compiled loops are cached when this install's folder is not the user's to write (a shared
    or system install): numba caches beside the sources, else in the user's cache folder, and with
    neither writable (a service account without a home) it raised "no locator available" at the first
    solve. Then a folder of the user's own in the temp directory. A NUMBA_CACHE_DIR set is left alone."""
    here = os.path.dirname(__file__)
    if "NUMBA_CACHE_DIR" in os.environ or os.access(os.path.join(here, "solvers"), os.W_OK):
        return
    home = os.path.join(os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "uwbswarm")
    user = getattr(os, "getuid", lambda: 0)()
    for folder in (home, os.path.join(tempfile.gettempdir(), f"uwbswarm-numba-{user}")):
        try:
            os.makedirs(folder, mode=0o700, exist_ok=True)
        except OSError:
            continue
        if os.access(folder, os.W_OK):
            os.environ["NUMBA_CACHE_DIR"] = folder
            return


_numba_cache_dir()

__all__ = [
    "ConfigError",
    "DatasetError",
    "DeviceError",
    "FrameError",
    "GeometryError",
    "UwbSwarmError",
    "__version__",
]
