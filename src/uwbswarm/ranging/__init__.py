"""Ranging: TWR timestamp physics, composable range error models, error statistics and fitted parameters.

- :mod:`~uwbswarm.ranging.twr`: SS-TWR, symmetric and asymmetric DS-TWR on 40-bit DW1000 tick counters.
- :mod:`~uwbswarm.ranging.models`: seeded error stages (noise, biases, NLOS, dropouts, stale, quantisation).
- :mod:`~uwbswarm.ranging.stats`: count / mean / std / median / MAD / p95 / share > 1 m per group.
- :mod:`~uwbswarm.ranging.preprocess`: abnormal ranges along a trajectory (jumps, stale repeats) and
  per-channel bias compensation from static-test statistics.
- :mod:`~uwbswarm.ranging.delays` and :mod:`~uwbswarm.ranging.common_bias`: per-node delays and the bias
  common to a tag's links, from range residuals.
- :mod:`~uwbswarm.ranging.fit` and :mod:`~uwbswarm.ranging.zhang`: the Zhang environments' error models.
"""

import lazy_loader

# Names load on first use (the stub __init__.pyi lists them), so importing one part of the package, or
# the CLI, does not pay for all of it (numba, scipy, pandas, gtsam).
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
