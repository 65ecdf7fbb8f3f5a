"""Type stub of the lazily loaded package (its names load on first use; see ``__init__.py``)."""

from .batch import StreamTrack, track_stream
from .ekf import DEFAULT_GATE_PROB, ClusterEkf, RangeUpdate, kalman_update
from .fixes import FixTrack, track_fixes
from .flight import BiasModel, FlightTrack, stale_mask, track_flight
from .graph import SmootherMode, cv_factor, smooth_gtsam
from .models import DEFAULT_Q, cluster_cv, cv_process_noise, cv_transition
from .stream import DEFAULT_MAX_GAP_S, RangeStream, StreamOptions
from .track import EkfHistory, TrackResult, initial_state, rts_smooth, run_ekf, track_ekf, track_rts

__all__ = [
    "DEFAULT_GATE_PROB",
    "DEFAULT_MAX_GAP_S",
    "DEFAULT_Q",
    "BiasModel",
    "ClusterEkf",
    "EkfHistory",
    "FixTrack",
    "FlightTrack",
    "RangeStream",
    "RangeUpdate",
    "SmootherMode",
    "StreamOptions",
    "StreamTrack",
    "TrackResult",
    "cluster_cv",
    "cv_factor",
    "cv_process_noise",
    "cv_transition",
    "initial_state",
    "kalman_update",
    "rts_smooth",
    "run_ekf",
    "smooth_gtsam",
    "stale_mask",
    "track_ekf",
    "track_fixes",
    "track_flight",
    "track_rts",
    "track_stream",
]
