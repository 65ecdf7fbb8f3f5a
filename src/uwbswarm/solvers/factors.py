"""GTSAM building blocks shared by the factor graphs of :mod:`uwbswarm.coop` and :mod:`uwbswarm.tracking`.

Anchors are ``Point3`` variables pinned by ``NonlinearEqualityPoint3`` so that every range is GTSAM's own
C++ ``RangeFactor3`` (a Python ``CustomFactor`` per range costs about 50 us per linearisation). A range's
noise is ``Isotropic.Sigma(1, sigma)``, wrapped in ``noiseModel.Robust`` with GTSAM's m-estimator of the
same name for a robust loss; GTSAM's Huber, Cauchy and Tukey costs are the same functions of the whitened
residual as this package's, with the same 95 %-efficiency constants (:data:`LOSS_CONSTANTS`).

Not imported by ``uwbswarm.solvers`` itself, so gtsam loads only where a graph is built.
"""

from __future__ import annotations

from enum import Enum
from typing import Any

import gtsam
import numpy as np
import numpy.typing as npt

from uwbswarm.errors import ConfigError
from uwbswarm.solvers.robust import LOSS_CONSTANTS

__all__ = ["LOSS_NAMES", "add_anchors", "anchor_key", "range_noise"]

FloatArray = npt.NDArray[np.float64]

#: Loss names a range factor accepts: plain least squares and the robust losses.
LOSS_NAMES = ("l2", "huber", "cauchy", "tukey")

_ESTIMATORS: dict[str, Any] = {
    "huber": gtsam.noiseModel.mEstimator.Huber,
    "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
    "tukey": gtsam.noiseModel.mEstimator.Tukey,
}


def range_noise(
    sigma: float, loss: str | Enum = "l2", loss_scale: float | None = None
) -> gtsam.noiseModel.Base:
    """1-D noise model ``sigma`` (m), wrapped in a GTSAM m-estimator unless ``loss`` is ``l2``.

    Parameters
    ----------
    sigma : float, m
    loss : str or a loss enum (its value is the name)
        One of :data:`LOSS_NAMES`.
    loss_scale : float, optional
        Loss constant in sigmas (default its 95 %-efficiency value).
    """
    name = str(loss.value if isinstance(loss, Enum) else loss).strip().lower()
    if name not in LOSS_NAMES:
        raise ConfigError(f"unknown loss {loss!r}; expected one of {', '.join(LOSS_NAMES)}")
    base = gtsam.noiseModel.Isotropic.Sigma(1, float(sigma))
    if name == "l2":
        return base
    c = (
        {key.value: float(val) for key, val in LOSS_CONSTANTS.items()}[name]
        if loss_scale is None
        else loss_scale
    )
    return gtsam.noiseModel.Robust.Create(_ESTIMATORS[name].Create(float(c)), base)


def anchor_key(m: int) -> int:
    """GTSAM key of anchor ``m`` (symbol ``a``)."""
    return int(gtsam.symbol("a", m))


def add_anchors(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, anchors: FloatArray) -> None:
    """Insert the anchors (M, 3) m as variables held fixed by ``NonlinearEqualityPoint3`` constraints."""
    for m, pos in enumerate(anchors):
        values.insert(anchor_key(m), pos)
        graph.add(gtsam.NonlinearEqualityPoint3(anchor_key(m), pos))
