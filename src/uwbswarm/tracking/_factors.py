"""GTSAM range factors and robust noise models for the tracking graphs.

The same factor as :mod:`uwbswarm.coop.factor_graph` uses: ARCHITECTURE.md lets ``tracking`` import only
``solvers`` and ``geometry``, so the 30 lines live here too (the loss names and constants come from
``uwbswarm.solvers``, plus ``l2``).

Anchor range factor: error ``e(p) = |p - a| - z`` on a ``Point3``, Jacobian ``(p - a)^T / |p - a|`` filled
only when GTSAM asks for it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gtsam
import numpy as np
import numpy.typing as npt

from uwbswarm.errors import ConfigError
from uwbswarm.solvers import LOSS_CONSTANTS

__all__ = ["LOSS_NAMES", "anchor_range_factor", "range_noise"]

FloatArray = npt.NDArray[np.float64]
#: What GTSAM passes to a custom error function: a list to fill with Jacobians, or None.
Jacobians = list[FloatArray] | None

#: Loss names accepted by the tracking graphs.
LOSS_NAMES = ("l2", "huber", "cauchy", "tukey")
_MIN_RANGE_M = 1e-9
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


def _anchor_error(
    anchor: FloatArray, measured: float
) -> Callable[[gtsam.CustomFactor, gtsam.Values, Jacobians], FloatArray]:
    def error(
        this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list[FloatArray] | None
    ) -> FloatArray:
        diff = values.atPoint3(this.keys()[0]) - anchor
        dist = max(float(np.sqrt(diff @ diff)), _MIN_RANGE_M)
        if jacobians is not None:
            jacobians[0] = (diff / dist).reshape(1, 3)  # d|p - a|/dp
        return np.array([dist - measured])

    return error


def anchor_range_factor(
    key: int, anchor: npt.ArrayLike, measured: float, noise: gtsam.noiseModel.Base
) -> gtsam.CustomFactor:
    """Unary range factor from the ``Point3`` at ``key`` to a known anchor (3,) m."""
    return gtsam.CustomFactor(
        noise, [key], _anchor_error(np.asarray(anchor, dtype=np.float64), float(measured))
    )
