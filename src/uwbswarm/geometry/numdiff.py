"""Central-difference Jacobians, the reference every analytic Jacobian in uwbswarm is tested against.

Written by hand (rather than ``scipy.optimize.approx_fprime``) because the functions here are batched: ``f``
maps a stack of states (..., n) to a stack of residuals (..., m), and one call per perturbed coordinate
differentiates every item of the batch at once.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import GeometryError

__all__ = ["central_difference_jacobian"]


def central_difference_jacobian(
    f: Callable[[FloatArray], npt.ArrayLike],
    x: npt.ArrayLike,
    step: float | npt.ArrayLike = 1e-6,
) -> FloatArray:
    """Jacobian of ``f`` at ``x`` by central differences, ``(f(x + h e_j) - f(x - h e_j)) / 2h``.

    Parameters
    ----------
    f : callable
        Maps (..., n) to (..., m) (or to (...,) for a scalar function), batched over the leading axes.
    x : (..., n) float
        Where to differentiate.
    step : float or (n,) float
        Step h per coordinate (absolute, in the units of x). The truncation error is O(h^2).

    Returns
    -------
    (..., m, n) float64
        ``J[..., i, j] = d f_i / d x_j`` (``m`` is 1 for a scalar function).
    """
    x0 = np.asarray(x, dtype=np.float64)
    if x0.ndim < 1:
        raise GeometryError(f"x has shape {x0.shape}; expected (..., n)")
    n = x0.shape[-1]
    h = np.broadcast_to(np.asarray(step, dtype=np.float64), (n,))
    if not (h > 0).all():
        raise GeometryError(f"step must be positive; got {h.tolist()}")
    columns = []
    for j in range(n):
        e = np.zeros(n)
        e[j] = h[j]
        fp = np.asarray(f(x0 + e), dtype=np.float64)
        fm = np.asarray(f(x0 - e), dtype=np.float64)
        if fp.ndim == x0.ndim - 1:
            fp, fm = fp[..., None], fm[..., None]
        columns.append((fp - fm) / (2.0 * h[j]))
    return np.stack(columns, axis=-1)
