"""Robust losses on normalised residuals: one vocabulary and one set of formulas for every estimator.

A residual ``u = r / sigma`` (dimensionless) costs ``rho(u)``; iteratively reweighted least squares (IRLS)
solves a weighted least-squares problem with ``w(u) = rho'(u) / u`` at every iteration:

======  ===================================================  =============================================
loss    rho(u)                                               w(u)
======  ===================================================  =============================================
l2      u^2 / 2                                              1
huber   u^2 / 2 for ``|u| <= c``, else ``c (|u| - c / 2)``   1 for ``|u| <= c``, else ``c / |u|``
cauchy  ``c^2 / 2 ln(1 + (u / c)^2)``                        ``1 / (1 + (u / c)^2)``
tukey   ``c^2 / 6 (1 - (1 - t^2)^3)``, ``t = min(|u|/c, 1)``  ``(1 - (u / c)^2)^2`` for ``|u| < c``, else 0
======  ===================================================  =============================================

The constants ``c`` (:data:`LOSS_CONSTANTS`) are the textbook values giving 95 % asymptotic efficiency on
Gaussian data (Huber 1.345, Cauchy 2.385, Tukey 4.685), in units of sigma, so no constant is tuned to any data
set. ``auto`` is not a function of the residual: it names the fault-exclusion pipeline of
:func:`~uwbswarm.solvers.solve_robust`. Each estimator takes the losses that mean something to it:
:data:`ROBUST_LOSSES` (per-epoch robust solver) or :data:`IRLS_LOSSES` (the joint cluster problem of
:mod:`uwbswarm.coop` and the GTSAM range factors), through ``Loss.parse(value, among=...)``.
"""

from __future__ import annotations

import numpy as np

from uwbswarm.arrays import FloatArray
from uwbswarm.choice import Choice

__all__ = ["IRLS_LOSSES", "LOSS_CONSTANTS", "ROBUST_LOSSES", "Loss", "irls_weights", "loss_rho"]


class Loss(Choice):
    """Robust loss names (accepts the string values, any case)."""

    __label__ = "loss"

    AUTO = "auto"
    L2 = "l2"
    HUBER = "huber"
    CAUCHY = "cauchy"
    TUKEY = "tukey"


#: The losses of :func:`~uwbswarm.solvers.solve_robust` (``auto``: Gauss-Newton, then fault exclusion).
ROBUST_LOSSES = (Loss.AUTO, Loss.HUBER, Loss.CAUCHY, Loss.TUKEY)
#: Plain least squares and the M-estimators (the joint cluster problem, the GTSAM range factors).
IRLS_LOSSES = (Loss.L2, Loss.HUBER, Loss.CAUCHY, Loss.TUKEY)

#: Tuning constants (in sigmas) that give 95 % asymptotic efficiency under Gaussian noise.
LOSS_CONSTANTS: dict[Loss, float] = {Loss.HUBER: 1.345, Loss.CAUCHY: 2.385, Loss.TUKEY: 4.685}


def loss_rho(u: FloatArray, loss: Loss, c: float) -> FloatArray:
    """Cost ``rho(u)`` of normalised residuals ``u`` (any shape); ``rho(u) ~ u^2 / 2`` near 0.

    ``loss`` is one of :data:`IRLS_LOSSES`; ``c`` its constant in the units of ``u``."""
    if loss is Loss.L2:
        return 0.5 * u * u
    a = np.abs(u)
    if loss is Loss.HUBER:
        return np.where(a <= c, 0.5 * u * u, c * (a - 0.5 * c))
    if loss is Loss.CAUCHY:
        return 0.5 * c * c * np.log1p((u / c) ** 2)
    # Tukey biweight: constant c^2/6 beyond c
    t = np.minimum(a / c, 1.0)
    return (c * c / 6.0) * (1.0 - (1.0 - t * t) ** 3)


def irls_weights(u: FloatArray, loss: Loss, c: float) -> FloatArray:
    """IRLS weights ``w(u) = rho'(u) / u`` in [0, 1] of residuals ``u`` (any shape).

    ``loss`` is one of :data:`IRLS_LOSSES`; ``c`` its constant in the units of ``u`` (pass ``u = r / sigma``
    and ``c`` in sigmas, or ``u = r`` and ``c`` times the scale: the Cauchy weight is the same expression)."""
    if loss is Loss.L2:
        return np.ones_like(u)
    if loss is Loss.CAUCHY:
        return 1.0 / (1.0 + (u / c) ** 2)
    a = np.abs(u)
    if loss is Loss.HUBER:
        return np.where(a <= c, 1.0, c / np.maximum(a, 1e-300))
    return np.where(a < c, (1.0 - (u / c) ** 2) ** 2, 0.0)
