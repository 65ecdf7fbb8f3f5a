"""uwbswarm.calibration: the scene from its own ranges (anchor positions, node delays, link offsets).

- :func:`calibrate_network`, :func:`calibrate_anchors`: a static network of nodes ranging each other
  (anchor auto-calibration, the TIERS all-to-all recordings) gives its layout up to a chosen gauge, with a
  delay and a covariance per node; nodes that move during the recording are found
  (:func:`static_parts`) and only their ranges from before the motion are used;
- :func:`calibrate_flight`: anchors and delays jointly with the tags' positions from flight data (a sparse
  bundle adjustment from the surveyed positions, under a stated prior);
- :func:`calibrate_static`: delays from a static test at known distances.

The package sits above ``coop`` and ``tracking`` (it may use them and ``solvers`` for its starts); the
estimators below it take its results through the bias table of :mod:`uwbswarm.io.biases`.
"""

import lazy_loader

__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
