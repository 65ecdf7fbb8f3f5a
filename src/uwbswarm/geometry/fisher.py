"""Fisher information, Cramer-Rao lower bounds and dilution of precision for range-only positioning.

A range ``d_i = |p - a_i| + n_i`` with ``n_i ~ N(0, sigma_i^2)`` carries the information
``u_i u_i^T / sigma_i^2`` about the position ``p`` (``u_i = (p - a_i) / |p - a_i|``, the unit line of
sight), so the Fisher information is ``J = sum_i u_i u_i^T / sigma_i^2`` and any unbiased estimator has
``Cov(p_hat) >= J^{-1}`` (the CRLB). Scalar figures:

* per-axis RMSE bound ``sqrt(trace(J^{-1}) / 3)`` (the same normalisation as Zhang et al.'s Eq. 10);
* position error bound ``PEB = sqrt(trace(J^{-1}))``;
* DOP from the geometry alone (``sigma = 1``): ``PDOP = sqrt(trace G)``, ``HDOP = sqrt(G_xx + G_yy)``,
  ``VDOP = sqrt(G_zz)`` with ``G = (H^T H)^{-1}``. Two-way ranging has no clock unknown, so ``GDOP`` equals
  ``PDOP`` (kept as its own field for callers that compare with pseudorange systems).

For a cluster of K tags with anchor ranges and tag-to-tag ranges the network information is the
(3K, 3K) matrix with blocks ``J_kk = sum_i u_ki u_ki^T / s_ki^2 + sum_l u_kl u_kl^T / s_kl^2`` and
``J_kl = -u_kl u_kl^T / s_kl^2`` (l != k), because a tag-tag range depends on both positions with opposite
gradients.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import GeometryError
from uwbswarm.estimate import DEFAULT_SIGMA_M
from uwbswarm.geometry.linalg import SigmaLike, cond_sym, inv_sym, range_sigma

__all__ = [
    "CrlbResult",
    "DopResult",
    "NetworkCrlbResult",
    "crlb",
    "dop",
    "fisher_information",
    "line_of_sight",
    "network_crlb",
    "network_fisher_information",
]

#: Information matrices whose condition number exceeds this are treated as singular (bound = inf).
SINGULAR_COND = 1e12


def _anchors(anchors: npt.ArrayLike) -> FloatArray:
    a = np.asarray(anchors, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] == 0:
        raise GeometryError(f"anchors have shape {a.shape}; expected (M, 3) with M >= 1, in metres")
    if not np.isfinite(a).all():
        raise GeometryError("anchors hold a non-finite coordinate")
    return a


def _points(points: npt.ArrayLike, name: str = "points") -> FloatArray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim < 1 or p.shape[-1] != 3:
        raise GeometryError(f"{name} have shape {p.shape}; expected (..., 3) in metres")
    return p


def line_of_sight(anchors: npt.ArrayLike, points: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Unit vectors from each anchor to each point and the distances.

    Parameters
    ----------
    anchors : (M, 3) float, m
    points : (..., 3) float, m

    Returns
    -------
    u : (..., M, 3) float64
        ``(p - a_i) / |p - a_i|``; NaN where the point sits on an anchor.
    d : (..., M) float64, m
    """
    a = _anchors(anchors)
    p = _points(points)
    diff = p[..., None, :] - a
    d = np.sqrt(np.einsum("...i,...i->...", diff, diff))
    with np.errstate(divide="ignore", invalid="ignore"):
        u = diff / np.where(d > 0.0, d, np.nan)[..., None]
    return u, d


def fisher_information(
    anchors: npt.ArrayLike,
    points: npt.ArrayLike,
    sigma: SigmaLike = DEFAULT_SIGMA_M,
) -> FloatArray:
    """Fisher information of the position from range measurements.

    Parameters
    ----------
    anchors : (M, 3) float, m
    points : (..., 3) float, m
        True (or assumed) tag positions.
    sigma : float, array_like (..., M) or callable sigma(d), m
        Range standard deviation; NaN marks an anchor that gives no range at that point. A callable is
        evaluated at the true distances.

    Returns
    -------
    (..., 3, 3) float64, 1/m^2
    """
    u, d = line_of_sight(anchors, points)
    s = range_sigma(sigma, d)
    w = np.where(np.isfinite(s) & np.isfinite(u[..., 0]), 1.0 / np.where(np.isfinite(s), s, 1.0) ** 2, 0.0)
    u = np.nan_to_num(u)
    return np.asarray(np.einsum("...m,...mi,...mj->...ij", w, u, u, optimize=True), dtype=np.float64)


@dataclass(frozen=True, slots=True)
class CrlbResult:
    """Cramer-Rao bound per point.

    Attributes
    ----------
    covariance : (..., 3, 3) float64, m^2
        ``J^{-1}``; ``inf`` on the diagonal where the information is singular.
    rmse_bound : (...,) float64, m
        ``sqrt(trace / 3)``: per-axis RMSE bound.
    peb : (...,) float64, m
        ``sqrt(trace)``: position error bound (3-D RMSE bound).
    axis_std : (..., 3) float64, m
        ``sqrt(diag)``.
    condition : (...,) float64
        2-norm condition number of the information matrix.
    n_links : (...,) int64
        Number of ranges that contribute.
    """

    covariance: FloatArray
    rmse_bound: FloatArray
    peb: FloatArray
    axis_std: FloatArray
    condition: FloatArray
    n_links: npt.NDArray[np.int64]


def _bound_from_information(info: FloatArray, known_height: bool) -> tuple[FloatArray, FloatArray]:
    """Invert (..., 3, 3) information (only its x, y block when the height is known)."""
    dims = 2 if known_height else 3
    block = info[..., :dims, :dims]
    cond = cond_sym(block)
    inv, _ = inv_sym(block)
    cov = np.zeros(info.shape, dtype=np.float64)
    cov[..., :dims, :dims] = inv
    singular = ~(cond < SINGULAR_COND)
    if singular.any():
        cov[singular] = np.diag([np.inf] * dims + [0.0] * (3 - dims))
    return cov, cond


def crlb(
    anchors: npt.ArrayLike,
    points: npt.ArrayLike,
    sigma: SigmaLike = DEFAULT_SIGMA_M,
    known_height: bool = False,
) -> CrlbResult:
    """Cramer-Rao lower bound on the position error.

    Parameters
    ----------
    anchors : (M, 3) float, m
    points : (..., 3) float, m
    sigma : float, array_like (..., M) or callable sigma(d), m
        As in :func:`fisher_information`.
    known_height : bool
        2-D mode: z is known, the bound covers x and y (the z variance is 0).

    Returns
    -------
    CrlbResult
    """
    info = fisher_information(anchors, points, sigma)
    cov, cond = _bound_from_information(info, known_height)
    tr = np.trace(cov, axis1=-2, axis2=-1)
    u, d = line_of_sight(anchors, points)
    s = range_sigma(sigma, d)
    n_links = (np.isfinite(s) & np.isfinite(u[..., 0])).sum(axis=-1).astype(np.int64)
    return CrlbResult(
        covariance=cov,
        rmse_bound=np.sqrt(tr / 3.0),
        peb=np.sqrt(tr),
        axis_std=np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1)),
        condition=cond,
        n_links=n_links,
    )


@dataclass(frozen=True, slots=True)
class DopResult:
    """Dilution of precision per point (dimensionless; multiply by the range sigma for metres).

    Attributes
    ----------
    gdop, pdop, hdop, vdop : (...,) float64
        ``gdop == pdop`` for two-way ranging (no clock unknown). ``inf`` for singular geometry.
    condition : (...,) float64
        Condition number of ``H^T H``.
    """

    gdop: FloatArray
    pdop: FloatArray
    hdop: FloatArray
    vdop: FloatArray
    condition: FloatArray


def dop(anchors: npt.ArrayLike, points: npt.ArrayLike, mask: npt.ArrayLike | None = None) -> DopResult:
    """Geometric dilution of precision of range-only positioning.

    Parameters
    ----------
    anchors : (M, 3) float, m
    points : (..., 3) float, m
    mask : (..., M) bool, optional
        Which anchors give a range (default all).

    Returns
    -------
    DopResult
    """
    sigma: FloatArray | float = 1.0
    if mask is not None:
        sigma = np.where(np.asarray(mask, dtype=bool), 1.0, np.nan)
    info = fisher_information(anchors, points, sigma)
    cov, cond = _bound_from_information(info, known_height=False)
    diag = np.diagonal(cov, axis1=-2, axis2=-1)
    pdop = np.sqrt(diag.sum(axis=-1))
    return DopResult(
        gdop=pdop,
        pdop=pdop.copy(),
        hdop=np.sqrt(diag[..., 0] + diag[..., 1]),
        vdop=np.sqrt(diag[..., 2]),
        condition=cond,
    )


def network_fisher_information(
    anchors: npt.ArrayLike,
    positions: npt.ArrayLike,
    sigma_anchor: npt.ArrayLike,
    sigma_inter: SigmaLike | None = None,
) -> FloatArray:
    """Fisher information of a cluster of tags from anchor ranges and tag-to-tag ranges.

    Parameters
    ----------
    anchors : (M, 3) float, m
    positions : (..., K, 3) float, m
        Tag positions.
    sigma_anchor : (..., K, M) float or scalar, m
        Standard deviation of the range tag k - anchor i; NaN where there is no link.
    sigma_inter : (..., K, K) float or scalar, m, optional
        Standard deviation of the tag k - tag l range; NaN where there is no link (the diagonal is ignored;
        the matrix should be symmetric, only its upper triangle is used). None: no inter-tag ranges.

    Returns
    -------
    (..., 3K, 3K) float64, 1/m^2
        Unknowns ordered x1, y1, z1, x2, ... .
    """
    p = _points(positions, "positions")
    if p.ndim < 2:
        raise GeometryError(f"positions have shape {p.shape}; expected (..., K, 3)")
    k = p.shape[-2]
    lead = p.shape[:-2]
    info_anchor = fisher_information(anchors, p, sigma_anchor)  # (..., K, 3, 3)
    out = np.zeros((*lead, k, 3, k, 3), dtype=np.float64)
    idx = np.arange(k)
    # Advanced indices separated by a slice put the K axis first: (K, ..., 3, 3).
    out[..., idx, :, idx, :] = np.moveaxis(info_anchor, -3, 0)
    if sigma_inter is not None:
        diff = p[..., :, None, :] - p[..., None, :, :]  # (..., K, K, 3)
        dist = np.sqrt(np.einsum("...i,...i->...", diff, diff))
        raw = sigma_inter(dist) if callable(sigma_inter) else sigma_inter
        try:
            sig = np.array(np.broadcast_to(np.asarray(raw, dtype=np.float64), dist.shape))
        except ValueError as err:
            raise GeometryError(
                f"sigma_inter has shape {np.shape(raw)}; expected a scalar or (..., {k}, {k})"
            ) from err
        sig[..., idx, idx] = np.nan  # the diagonal (a tag to itself) is ignored
        s = range_sigma(sig, dist, name="sigma_inter")
        upper = np.triu(np.ones((k, k), dtype=bool), 1)
        ok = np.isfinite(s) & upper & (dist > 0.0)
        w = np.where(ok, 1.0 / np.where(ok, s, 1.0) ** 2, 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.where(ok[..., None], diff / np.where(dist > 0.0, dist, 1.0)[..., None], 0.0)
        block = w[..., None, None] * u[..., :, None] * u[..., None, :]  # (..., K, K, 3, 3)
        block = block + np.swapaxes(np.swapaxes(block, -3, -4), -1, -2)  # symmetrise the upper triangle
        diag = block.sum(axis=-3)  # (..., K, 3, 3)
        out -= np.swapaxes(block, -2, -3)
        out[..., idx, :, idx, :] += np.moveaxis(diag, -3, 0)
    return out.reshape(*lead, 3 * k, 3 * k)


@dataclass(frozen=True, slots=True)
class NetworkCrlbResult:
    """Per-tag bounds from the network (cooperative) Fisher information.

    Attributes
    ----------
    covariance : (..., K, 3, 3) float64, m^2
        Diagonal blocks of the inverse network information (``inf`` where singular).
    rmse_bound : (..., K) float64, m
        ``sqrt(trace / 3)`` per tag.
    peb : (..., K) float64, m
    condition : (...,) float64
        Condition number of the whole (3K, 3K) information matrix.
    """

    covariance: FloatArray
    rmse_bound: FloatArray
    peb: FloatArray
    condition: FloatArray


def network_crlb(
    anchors: npt.ArrayLike,
    positions: npt.ArrayLike,
    sigma_anchor: npt.ArrayLike,
    sigma_inter: SigmaLike | None = None,
) -> NetworkCrlbResult:
    """Per-tag CRLB of a cluster with anchor and tag-to-tag ranges (:func:`network_fisher_information`)."""
    info = network_fisher_information(anchors, positions, sigma_anchor, sigma_inter)
    k = info.shape[-1] // 3
    lead = info.shape[:-2]
    ev = np.linalg.eigvalsh(info)
    hi = np.abs(ev).max(axis=-1)
    lo = np.abs(ev).min(axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = np.where(lo > hi * 1e-15, hi / lo, np.inf)
    singular = ~(cond < SINGULAR_COND)
    safe = np.where(singular[..., None, None], np.eye(3 * k), info)
    inv = np.linalg.inv(safe).reshape(*lead, k, 3, k, 3)
    idx = np.arange(k)
    blocks = np.moveaxis(inv[..., idx, :, idx, :], 0, -3)
    blocks = np.where(singular[..., None, None, None], np.where(np.eye(3) > 0, np.inf, 0.0), blocks)
    tr = np.trace(blocks, axis1=-2, axis2=-1)
    return NetworkCrlbResult(covariance=blocks, rmse_bound=np.sqrt(tr / 3.0), peb=np.sqrt(tr), condition=cond)
