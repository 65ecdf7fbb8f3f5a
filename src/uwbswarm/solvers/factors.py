"""GTSAM building blocks shared by the factor graphs of :mod:`uwbswarm.coop` and :mod:`uwbswarm.tracking`.

Anchors are ``Point3`` variables pinned by ``NonlinearEqualityPoint3`` so that every range is GTSAM's own
C++ ``RangeFactor3`` (a Python ``CustomFactor`` per range costs about 50 us per linearisation). A range's
noise is ``Isotropic.Sigma(1, sigma)``, wrapped in ``noiseModel.Robust`` with GTSAM's m-estimator of the
same name for a robust loss; GTSAM's Huber, Cauchy and Tukey costs are the same functions of the whitened
residual as this package's, with the same 95 %-efficiency constants (:data:`LOSS_CONSTANTS`).

Not imported by ``uwbswarm.solvers`` itself, so gtsam loads only where a graph is built.
"""

from __future__ import annotations

from typing import Any

import gtsam

from uwbswarm.arrays import FloatArray
from uwbswarm.solvers.loss import IRLS_LOSSES, LOSS_CONSTANTS, Loss

__all__ = ["LOSS_NAMES", "add_anchors", "anchor_key", "range_noise"]

#: Loss names a range factor accepts: plain least squares and the robust losses.
LOSS_NAMES = tuple(loss.value for loss in IRLS_LOSSES)

_ESTIMATORS: dict[Loss, Any] = {
    Loss.HUBER: gtsam.noiseModel.mEstimator.Huber,
    Loss.CAUCHY: gtsam.noiseModel.mEstimator.Cauchy,
    Loss.TUKEY: gtsam.noiseModel.mEstimator.Tukey,
}


def range_noise(
    sigma: float, loss: Loss | str = "l2", loss_scale: float | None = None
) -> gtsam.noiseModel.Base:
    """1-D noise model ``sigma`` (m), wrapped in a GTSAM m-estimator unless ``loss`` is ``l2``.

    Parameters
    ----------
    sigma : float, m
    loss : Loss or str
        One of :data:`~uwbswarm.solvers.loss.IRLS_LOSSES` (:data:`LOSS_NAMES`).
    loss_scale : float, optional
        Loss constant in sigmas (default its 95 %-efficiency value).
    """
    kind = Loss.parse(loss, among=IRLS_LOSSES)
    base = gtsam.noiseModel.Isotropic.Sigma(1, float(sigma))
    if kind is Loss.L2:
        return base
    c = LOSS_CONSTANTS[kind] if loss_scale is None else loss_scale
    return gtsam.noiseModel.Robust.Create(_ESTIMATORS[kind].Create(float(c)), base)


def anchor_key(m: int) -> int:
    """GTSAM key of anchor ``m`` (symbol ``a``)."""
    return int(gtsam.symbol("a", m))


def add_anchors(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, anchors: FloatArray) -> None:
    """Insert the anchors (M, 3) m as variables held fixed by ``NonlinearEqualityPoint3`` constraints."""
    for m, pos in enumerate(anchors):
        values.insert(anchor_key(m), pos)
        graph.add(gtsam.NonlinearEqualityPoint3(anchor_key(m), pos))
