"""uwbswarm.coop: the joint cluster problem with inter-UAV ranges.

Own sparse Levenberg-Marquardt solver (:func:`solve_cluster`, :func:`solve_cluster_links`,
:func:`solve_cluster_epochs`), a GTSAM factor-graph backend of the same problem (:func:`solve_cluster_gtsam`),
moving anchors on a ground robot (:mod:`uwbswarm.coop.moving`) and formation-keeping metrics
(:mod:`uwbswarm.coop.formation`).
"""

import lazy_loader

# Names load on first use (the stub __init__.pyi lists them), so importing one part of the package, or
# the CLI, does not pay for all of it (numba, scipy, pandas, gtsam).
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
