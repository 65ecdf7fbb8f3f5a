"""Small batched linear algebra for 2x2 and 3x3 symmetric matrices, plus the sigma(d) resolution rule.

NumPy's batched ``inv`` / ``eigvalsh`` call LAPACK once per matrix, which costs about 0.7-1 microsecond per
3x3 matrix; the solvers invert millions of 3x3 normal matrices per second, so the closed forms (cofactors
for the inverse, the trigonometric method for symmetric eigenvalues) are written out here by hand and
checked against NumPy in the tests.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import GeometryError

__all__ = [
    "FloatArray",
    "SigmaLike",
    "cond_sym",
    "eigvals_sym",
    "inv_sym",
    "matvec",
    "range_sigma",
]

#: A range standard deviation: a scalar (m), an array broadcastable to the ranges (m, NaN = no link), or a
#: model ``sigma(d)`` mapping distances (m) to standard deviations (m).
SigmaLike = float | npt.ArrayLike | Callable[[FloatArray], npt.ArrayLike]


def range_sigma(sigma: SigmaLike, distances: FloatArray, name: str = "sigma") -> FloatArray:
    """Resolve a scalar, array or ``sigma(d)`` model to per-range standard deviations.

    Parameters
    ----------
    sigma : float, array_like or callable
        Scalar (m); an array broadcastable to ``distances.shape`` (m; NaN marks a link that does not exist);
        or a callable evaluated element-wise on ``distances``.
    distances : (..., M) float, m
        The distances the model is evaluated at (true distances for bounds, measured ranges for solvers).

    Returns
    -------
    (..., M) float64, m
        NaN where the link does not exist.

    Raises
    ------
    GeometryError
        If the shape does not broadcast or a value is zero or negative.
    """
    if callable(sigma):
        with np.errstate(invalid="ignore"):
            raw = np.asarray(sigma(np.asarray(distances, dtype=np.float64)), dtype=np.float64)
    else:
        raw = np.asarray(sigma, dtype=np.float64)
    try:
        out = np.broadcast_to(raw, distances.shape)
    except ValueError as err:
        raise GeometryError(
            f"{name} has shape {raw.shape}; expected a scalar or an array broadcastable to {distances.shape}"
        ) from err
    with np.errstate(invalid="ignore"):
        bad = raw <= 0.0 if raw.ndim == 0 else out <= 0.0  # a scalar is checked once, not per range
    if bad.any():
        raise GeometryError(
            f"{name} must be positive (m); found {float(raw if raw.ndim == 0 else out[bad].flat[0])!r}"
        )
    return out


def inv_sym(a: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Inverse and determinant of a stack of symmetric (D, D) matrices, D in {1, 2, 3}.

    Parameters
    ----------
    a : (..., D, D) float
        Symmetric matrices (only used as such: the inverse is the cofactor form of a symmetric matrix).

    Returns
    -------
    inverse : (..., D, D) float64
        ``inf``-free: singular matrices give NaN.
    det : (...,) float64
    """
    d = a.shape[-1]
    if d == 1:
        det = a[..., 0, 0].copy()
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(det != 0.0, 1.0 / det, np.nan)[..., None, None]
        return inv, det
    cof = np.empty(a.shape, dtype=np.float64)
    if d == 2:
        a00, a01, a11 = a[..., 0, 0], a[..., 0, 1], a[..., 1, 1]
        det = a00 * a11 - a01 * a01
        cof[..., 0, 0], cof[..., 1, 1] = a11, a00
        cof[..., 0, 1] = cof[..., 1, 0] = -a01
    elif d == 3:
        a00, a01, a02 = a[..., 0, 0], a[..., 0, 1], a[..., 0, 2]
        a11, a12, a22 = a[..., 1, 1], a[..., 1, 2], a[..., 2, 2]
        c00 = a11 * a22 - a12 * a12
        c01 = a02 * a12 - a01 * a22
        c02 = a01 * a12 - a02 * a11
        det = a00 * c00 + a01 * c01 + a02 * c02
        cof[..., 0, 0] = c00
        cof[..., 1, 1] = a00 * a22 - a02 * a02
        cof[..., 2, 2] = a00 * a11 - a01 * a01
        cof[..., 0, 1] = cof[..., 1, 0] = c01
        cof[..., 0, 2] = cof[..., 2, 0] = c02
        cof[..., 1, 2] = cof[..., 2, 1] = a01 * a02 - a00 * a12
    else:
        det = np.linalg.det(a)
        with np.errstate(invalid="ignore"):
            return np.asarray(np.linalg.pinv(a, hermitian=True), dtype=np.float64), np.asarray(
                det, np.float64
            )
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(det != 0.0, 1.0 / det, np.nan)
    cof *= scale[..., None, None]
    return cof, det


def matvec(a: FloatArray, v: FloatArray) -> FloatArray:
    """``a @ v`` for stacks of small matrices (..., D, D) and vectors (..., D), written out per entry.

    NumPy reduces a length-3 axis slowly; D^2 whole-array multiply-adds are several times faster.
    """
    d = a.shape[-1]
    out = np.empty(v.shape, dtype=np.float64)
    for i in range(d):
        acc = a[..., i, 0] * v[..., 0]
        for j in range(1, d):
            acc += a[..., i, j] * v[..., j]
        out[..., i] = acc
    return out


def eigvals_sym(a: FloatArray) -> FloatArray:
    """Eigenvalues of symmetric (..., D, D) matrices in ascending order (closed form for D <= 3).

    Returns
    -------
    (..., D) float64
    """
    d = a.shape[-1]
    if d == 1:
        return a[..., 0, :].copy()
    if d == 2:
        m = 0.5 * (a[..., 0, 0] + a[..., 1, 1])
        h = np.hypot(0.5 * (a[..., 0, 0] - a[..., 1, 1]), a[..., 0, 1])
        return np.stack([m - h, m + h], -1)
    if d != 3:
        return np.asarray(np.linalg.eigvalsh(a), dtype=np.float64)
    # Trigonometric solution of the characteristic cubic of a symmetric 3x3 matrix.
    a00, a01, a02 = a[..., 0, 0], a[..., 0, 1], a[..., 0, 2]
    a11, a12, a22 = a[..., 1, 1], a[..., 1, 2], a[..., 2, 2]
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    p = np.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1) / 6.0)
    detb = b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(p > 0.0, detb / (2.0 * p**3), 0.0)
    phi = np.arccos(np.clip(r, -1.0, 1.0)) / 3.0
    e_hi = q + 2.0 * p * np.cos(phi)
    e_lo = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    out = np.empty((*q.shape, 3), dtype=np.float64)
    out[..., 0], out[..., 2] = e_lo, e_hi
    out[..., 1] = 3.0 * q - e_hi - e_lo
    return out


def cond_sym(a: FloatArray) -> FloatArray:
    """2-norm condition number of symmetric positive semi-definite (..., D, D) matrices.

    Returns
    -------
    (...,) float64
        ``inf`` for singular matrices, NaN where the input holds NaN.
    """
    ev = eigvals_sym(a)
    lo = np.abs(ev).min(axis=-1)
    hi = np.abs(ev).max(axis=-1)
    # The closed-form eigenvalues carry an absolute error of about eps * |A|, so anything below that is 0.
    tiny = hi * 1e-13
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(lo > tiny, hi / lo, np.where(np.isnan(hi), np.nan, np.inf))
