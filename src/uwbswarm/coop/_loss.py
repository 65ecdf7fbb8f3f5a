"""Robust losses for iteratively reweighted least squares (IRLS) on normalised residuals.

A residual ``u = (d - z) / sigma`` (dimensionless) costs ``rho(u)``; IRLS solves a weighted least-squares
problem with ``w(u) = rho'(u) / u`` at every iteration. The tuning constants ``c`` are the textbook values
giving 95 % asymptotic efficiency on Gaussian data (Huber 1.345, Cauchy 2.385, Tukey 4.685), in units of
sigma, so no constant is tuned to any data set.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from uwbswarm.choice import Choice
from uwbswarm.solvers import LOSS_CONSTANTS

__all__ = ["DEFAULT_SCALE", "Loss", "loss_rho", "loss_weights"]

FloatArray = npt.NDArray[np.float64]


class Loss(Choice):
    """Robust loss names: ``l2`` plus the M-estimators of ``uwbswarm.solvers.Loss`` (same spelling).

    Kept separate from the solvers' enum because that one has ``auto`` (their fault-exclusion pipeline),
    which has no meaning for a joint problem, and lacks plain least squares."""

    __label__ = "loss"

    L2 = "l2"
    HUBER = "huber"
    CAUCHY = "cauchy"
    TUKEY = "tukey"


#: Loss constants in sigmas: the solvers' 95 %-efficiency values (l2 has none; 1 is a placeholder).
DEFAULT_SCALE: dict[Loss, float] = {Loss.L2: 1.0} | {
    Loss(key.value): float(value) for key, value in LOSS_CONSTANTS.items()
}


def loss_rho(u: FloatArray, loss: Loss, c: float) -> FloatArray:
    """Cost ``rho(u)`` of normalised residuals ``u`` (any shape); ``rho(u) ~ u^2 / 2`` near 0."""
    a = np.abs(u)
    if loss is Loss.L2:
        return 0.5 * u * u
    if loss is Loss.HUBER:
        return np.where(a <= c, 0.5 * u * u, c * (a - 0.5 * c))
    if loss is Loss.CAUCHY:
        return 0.5 * c * c * np.log1p((u / c) ** 2)
    # Tukey biweight: constant c^2/6 beyond c
    t = np.minimum(a / c, 1.0)
    return (c * c / 6.0) * (1.0 - (1.0 - t * t) ** 3)


def loss_weights(u: FloatArray, loss: Loss, c: float) -> FloatArray:
    """IRLS weights ``w(u) = rho'(u) / u`` in [0, 1] (any shape)."""
    a = np.abs(u)
    if loss is Loss.L2:
        return np.ones_like(u)
    if loss is Loss.HUBER:
        return np.where(a <= c, 1.0, c / np.maximum(a, 1e-300))
    if loss is Loss.CAUCHY:
        return 1.0 / (1.0 + (u / c) ** 2)
    return np.where(a < c, (1.0 - (u / c) ** 2) ** 2, 0.0)
