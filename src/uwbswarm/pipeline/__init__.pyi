"""Type stub of the lazily loaded package (its names load on first use; see ``__init__.py``)."""

from .moving import platform_from_tracks, solve_moving
from .options import DEFAULT_MAX_GAP_S, CalibrationMode, ChannelMode, SolveOptions, TrackMode
from .solve import SolveRun, solve_ranges

__all__ = [
    "DEFAULT_MAX_GAP_S",
    "CalibrationMode",
    "ChannelMode",
    "SolveOptions",
    "SolveRun",
    "TrackMode",
    "platform_from_tracks",
    "solve_moving",
    "solve_ranges",
]
