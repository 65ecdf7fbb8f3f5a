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

import lazy_loader

# Names load on first use (the stub __init__.pyi lists them), so importing one part of the package, or
# the CLI, does not pay for all of it (numba, scipy, pandas, gtsam).
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
