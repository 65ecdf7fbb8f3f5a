"""uwbswarm.tracking: filters and smoothers over time for one UAV or a cluster.

- :class:`ClusterEkf` / :func:`track_ekf`: constant-velocity EKF with sequential per-range updates, gating,
  optional robust update, inter-UAV ranges as joint updates;
- :func:`track_rts` / :func:`rts_smooth`: Rauch-Tung-Striebel smoothing of the EKF;
- :func:`track_fixes`: Kalman filter and RTS smoother on per-epoch fixes and their covariances (loosely
  coupled; inherits the solver's fault exclusion);
- :func:`smooth_gtsam`: batch or ISAM2 smoothing of the cluster as a GTSAM factor graph;
- :func:`track_flight`: robust whole-flight smoothing with range-bias self-calibration (the real-data
  pipeline behind ``uwbswarm solve --track smoother``).
"""

from __future__ import annotations

from uwbswarm.tracking.bank import TrackBank, TrackStep
from uwbswarm.tracking.ekf import DEFAULT_GATE_PROB, ClusterEkf, RangeUpdate, kalman_update
from uwbswarm.tracking.fixes import FixTrack, track_fixes
from uwbswarm.tracking.flight import BiasModel, FlightTrack, stale_mask, track_flight
from uwbswarm.tracking.graph import SmootherMode, cv_factor, smooth_gtsam
from uwbswarm.tracking.models import DEFAULT_Q, cluster_cv, cv_process_noise, cv_transition
from uwbswarm.tracking.track import (
    EkfHistory,
    TrackResult,
    initial_state,
    rts_smooth,
    run_ekf,
    track_ekf,
    track_rts,
)

__all__ = [
    "DEFAULT_GATE_PROB",
    "DEFAULT_Q",
    "BiasModel",
    "ClusterEkf",
    "EkfHistory",
    "FixTrack",
    "FlightTrack",
    "RangeUpdate",
    "SmootherMode",
    "TrackBank",
    "TrackResult",
    "TrackStep",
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
]
