"""Simulation: both papers' scenes and flights, closed-loop navigation, synthetic datasets, sweeps.

- :mod:`~uwbswarm.sim.scenes`: the Zhang anchors and planned formations (shipped with the package);
- :mod:`~uwbswarm.sim.formations`: line / V / grid / circle formations; straight, climb, circle, disperse;
- :mod:`~uwbswarm.sim.tiers`: the TIERS UGV / beacon layouts, tags, flights and TDMA ranging;
- :mod:`~uwbswarm.sim.aiding`: urban GNSS and VIO error models;
- :mod:`~uwbswarm.sim.navigation`: point-mass multirotor flown with UWB feedback;
- :mod:`~uwbswarm.sim.lidar`: point clouds and the KD-tree ground-truth tracker;
- :mod:`~uwbswarm.sim.zhang_synth`: synthetic Zhang campaigns and datasets in the authors' layout;
- :mod:`~uwbswarm.sim.tiers_campaign`: the TIERS experiments as tables;
- :mod:`~uwbswarm.sim.sweep`: Monte Carlo sweeps on Dask.
"""

import lazy_loader

# Names load on first use (the stub __init__.pyi lists them), so importing one part of the package, or
# the CLI, does not pay for all of it (numba, scipy, pandas, gtsam).
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
