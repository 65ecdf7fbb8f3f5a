"""GTSAM helpers of the tracking graphs: robust range noise models and anchors as fixed variables.

The same helpers as :mod:`uwbswarm.coop.factor_graph` has: ARCHITECTURE.md lets ``tracking`` import only
``solvers`` and ``geometry``, so these 30 lines live here too (the loss names and constants come from
``uwbswarm.solvers``, plus ``l2``). Anchors are ``Point3`` variables pinned by ``NonlinearEqualityPoint3``
so that every range is a C++ ``RangeFactor3`` (a Python ``CustomFactor`` per range costs about 50 us per
linearisation, which dominated the run time).
"""

from __future__ import annotations

from typing import Any

import gtsam
import numpy as np
import numpy.typing as npt

from uwbswarm.errors import ConfigError
from uwbswarm.solvers import LOSS_CONSTANTS

__all__ = ["LOSS_NAMES", "add_anchors", "anchor_key", "range_noise"]

FloatArray = npt.NDArray[np.float64]

#: Loss names accepted by the tracking graphs.
LOSS_NAMES = ("l2", "huber", "cauchy", "tukey")
_ESTIMATORS: dict[str, Any] = {
    "huber": gtsam.noiseModel.mEstimator.Huber,
    "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
    "tukey": gtsam.noiseModel.mEstimator.Tukey,
}


def range_noise(sigma: float, loss: str = "l2", loss_scale: float | None = None) -> gtsam.noiseModel.Base:
    """1-D noise model ``sigma`` (m), wrapped in a GTSAM m-estimator unless ``loss`` is ``l2``."""
    name = str(loss).lower()
    if name not in LOSS_NAMES:
        raise ConfigError(f"unknown loss {loss!r}; expected one of {', '.join(LOSS_NAMES)}")
    base = gtsam.noiseModel.Isotropic.Sigma(1, float(sigma))
    if name == "l2":
        return base
    consts = {key.value: float(val) for key, val in LOSS_CONSTANTS.items()}
    c = consts[name] if loss_scale is None else float(loss_scale)
    return gtsam.noiseModel.Robust.Create(_ESTIMATORS[name].Create(c), base)


def anchor_key(m: int) -> int:
    """GTSAM key of anchor ``m`` (symbol ``a``)."""
    return int(gtsam.symbol("a", m))


def add_anchors(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, anchors: FloatArray) -> None:
    """Insert the anchors (M, 3) m as variables held fixed by ``NonlinearEqualityPoint3`` constraints."""
    for m, pos in enumerate(anchors):
        values.insert(anchor_key(m), pos)
        graph.add(gtsam.NonlinearEqualityPoint3(anchor_key(m), pos))
