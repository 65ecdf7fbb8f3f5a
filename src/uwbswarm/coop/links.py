"""The ranges of one epoch as flat index arrays, and the residuals and Jacobian of the cluster problem.

See :mod:`uwbswarm.coop.joint` for the cost, the block structure of the Jacobian and the gauge rule that
:func:`observable` implements.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

from uwbswarm.arrays import FloatArray, IntArray
from uwbswarm.errors import GeometryError
from uwbswarm.estimate import DEFAULT_SIGMA_M

__all__ = [
    "ClusterLinks",
    "build_links",
    "cluster_jacobian",
    "cluster_residuals",
    "links_from_edges",
    "observable",
]

_MIN_RANGE_M = 1e-9


@dataclass(frozen=True, slots=True)
class ClusterLinks:
    """The finite ranges of one epoch as flat index arrays (L_a anchor links, L_i inter links).

    Attributes
    ----------
    anchors : (M, 3) float, m
    a_uav, a_anchor : (L_a,) int
        UAV and anchor index of each anchor range.
    a_range, a_sigma : (L_a,) float, m
    i_uav, j_uav : (L_i,) int
        The two UAVs of each inter-UAV range (``i < j``; one measurement per unordered pair).
    i_range, i_sigma : (L_i,) float, m
    n_uav : int
        K.
    """

    anchors: FloatArray
    a_uav: IntArray
    a_anchor: IntArray
    a_range: FloatArray
    a_sigma: FloatArray
    i_uav: IntArray
    j_uav: IntArray
    i_range: FloatArray
    i_sigma: FloatArray
    n_uav: int


def _anchors_and_ranges(anchors: npt.ArrayLike, ranges: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Anchors (M, 3), finite, and one epoch's ranges (K, M) as float arrays, or a GeometryError."""
    a = np.asarray(anchors, dtype=np.float64)
    r = np.asarray(ranges, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 1:
        raise GeometryError(f"anchors have shape {a.shape}; expected (M, 3) with M >= 1")
    if r.ndim != 2 or r.shape[1] != a.shape[0]:
        raise GeometryError(
            f"ranges have shape {r.shape}; expected (K, {a.shape[0]}) for {a.shape[0]} anchors"
        )
    if not np.all(np.isfinite(a)):
        raise GeometryError("anchors contain non-finite coordinates")
    return a, r


def _sigma_array(sigma: float | npt.ArrayLike, shape: tuple[int, ...], name: str) -> FloatArray:
    s = np.asarray(sigma, dtype=np.float64)
    try:
        s = np.broadcast_to(s, shape)
    except ValueError as err:
        raise GeometryError(f"{name} has shape {s.shape}; expected a scalar or {shape}") from err
    return s


def build_links(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    inter_ranges: npt.ArrayLike | None = None,
    *,
    sigma: float | npt.ArrayLike = DEFAULT_SIGMA_M,
    sigma_inter: float | npt.ArrayLike | None = None,
) -> ClusterLinks:
    """Collect the finite ranges of one epoch.

    Parameters
    ----------
    anchors : (M, 3) float, m
    ranges : (K, M) float, m
        Anchor ranges, NaN where missing (non-positive values count as missing too).
    inter_ranges : (K, K) float, m, optional
        Inter-UAV ranges, NaN where missing. Each unordered pair is one measurement: when both (i, j) and
        (j, i) are finite their mean is used with the sigma of (i, j) (conservative: the two directions of a
        two-way exchange are not independent). The diagonal is ignored.
    sigma : float or (K, M) float, m
    sigma_inter : float or (K, K) float, m, optional
        Defaults to ``sigma`` when that is a scalar, else 0.1 m.
    """
    a, r = _anchors_and_ranges(anchors, ranges)
    k_count = r.shape[0]
    s_a = _sigma_array(sigma, r.shape, "sigma")
    if inter_ranges is None:
        ii = jj = np.zeros(0, dtype=np.int64)
        zi = si = np.zeros(0)
    else:
        q = np.asarray(inter_ranges, dtype=np.float64)
        if q.shape != (k_count, k_count):
            raise GeometryError(f"inter_ranges have shape {q.shape}; expected ({k_count}, {k_count})")
        if sigma_inter is None:
            sigma_inter = float(np.asarray(sigma)) if np.ndim(sigma) == 0 else DEFAULT_SIGMA_M
        s_i = _sigma_array(sigma_inter, q.shape, "sigma_inter")
        q = np.where((q > 0) & np.isfinite(s_i) & (s_i > 0), q, np.nan)
        qt = q.T
        mean = np.where(np.isnan(q), qt, np.where(np.isnan(qt), q, 0.5 * (q + qt)))
        s_sym = np.where(np.isnan(q), s_i.T, s_i)
        iu, ju = np.triu_indices(k_count, 1)
        keep = np.isfinite(mean[iu, ju])
        ii, jj = iu[keep].astype(np.int64), ju[keep].astype(np.int64)
        zi, si = mean[ii, jj], s_sym[ii, jj]
    return links_from_edges(
        a,
        r,
        np.stack([ii, jj], axis=1),
        np.asarray(zi, dtype=np.float64),
        sigma=s_a,
        sigma_inter=np.asarray(si, dtype=np.float64),
    )


def links_from_edges(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    edges: npt.ArrayLike,
    edge_ranges: npt.ArrayLike,
    *,
    sigma: float | npt.ArrayLike = DEFAULT_SIGMA_M,
    sigma_inter: float | npt.ArrayLike = DEFAULT_SIGMA_M,
) -> ClusterLinks:
    """Collect one epoch's ranges with the inter-UAV ranges given as an edge list (large clusters).

    Parameters
    ----------
    anchors : (M, 3) float, m
    ranges : (K, M) float, m
        Anchor ranges, NaN (or <= 0) where missing.
    edges : (L, 2) int
        UAV index pairs; each row is one measurement (no symmetrisation is done here).
    edge_ranges : (L,) float, m
        NaN (or <= 0) rows are dropped.
    sigma : float or (K, M) float, m
    sigma_inter : float or (L,) float, m
    """
    a, r = _anchors_and_ranges(anchors, ranges)
    k_count = r.shape[0]
    e = np.asarray(edges)
    z = np.asarray(edge_ranges, dtype=np.float64)
    if e.size == 0:
        e = np.zeros((0, 2), dtype=np.int64)
    if e.ndim != 2 or e.shape[1] != 2 or z.shape != (e.shape[0],):
        raise GeometryError(f"edges have shape {e.shape} and edge_ranges {z.shape}; expected (L, 2) and (L,)")
    e = e.astype(np.int64)
    if e.size and (e.min() < 0 or e.max() >= k_count or np.any(e[:, 0] == e[:, 1])):
        raise GeometryError(f"edges must join two different UAVs in 0..{k_count - 1}")
    s_a = _sigma_array(sigma, r.shape, "sigma")
    s_i = _sigma_array(sigma_inter, z.shape, "sigma_inter")
    ok = np.isfinite(r) & (r > 0) & np.isfinite(s_a) & (s_a > 0)
    ka, ma = np.nonzero(ok)
    ok_i = np.isfinite(z) & (z > 0) & np.isfinite(s_i) & (s_i > 0)
    return ClusterLinks(
        anchors=a,
        a_uav=ka.astype(np.int64),
        a_anchor=ma.astype(np.int64),
        a_range=r[ka, ma],
        a_sigma=s_a[ka, ma],
        i_uav=e[ok_i, 0],
        j_uav=e[ok_i, 1],
        i_range=z[ok_i],
        i_sigma=s_i[ok_i],
        n_uav=k_count,
    )


def cluster_jacobian(x: FloatArray, links: ClusterLinks) -> tuple[FloatArray, sp.csr_matrix]:
    """Normalised residuals and their Jacobian at positions ``x``.

    Parameters
    ----------
    x : (K, 3) float, m
    links : ClusterLinks

    Returns
    -------
    u : (L_a + L_i,) float
        ``(d - z) / sigma``, anchor ranges first.
    J : (L_a + L_i, 3K) scipy.sparse.csr_matrix, 1/m... dimensionless per metre
        ``du/dx`` with the block structure drawn in the module docstring.
    """
    k3 = 3 * links.n_uav
    da = x[links.a_uav] - links.anchors[links.a_anchor]
    na = np.maximum(np.linalg.norm(da, axis=1), _MIN_RANGE_M)
    di = x[links.i_uav] - x[links.j_uav]
    ni = np.maximum(np.linalg.norm(di, axis=1), _MIN_RANGE_M)
    la, li = na.size, ni.size
    u = np.concatenate([(na - links.a_range) / links.a_sigma, (ni - links.i_range) / links.i_sigma])
    ga = da / (na * links.a_sigma)[:, None]
    gi = di / (ni * links.i_sigma)[:, None]
    off = np.arange(3)
    rows = np.concatenate(
        [np.repeat(np.arange(la), 3), np.repeat(la + np.arange(li), 3), np.repeat(la + np.arange(li), 3)]
    )
    cols = np.concatenate(
        [
            (3 * links.a_uav[:, None] + off).ravel(),
            (3 * links.i_uav[:, None] + off).ravel(),
            (3 * links.j_uav[:, None] + off).ravel(),
        ]
    )
    vals = np.concatenate([ga.ravel(), gi.ravel(), -gi.ravel()])
    jac = sp.csr_matrix((vals, (rows, cols)), shape=(la + li, k3))
    return u, jac


#: Up to this many UAVs the connected components come from label propagation on the edge list, which for
#: small clusters costs a fraction of building the sparse adjacency matrix scipy's routine needs.
_SMALL_CLUSTER = 64


def _components(k_count: int, i: npt.NDArray[np.int64], j: npt.NDArray[np.int64]) -> tuple[int, IntArray]:
    """Number of connected components of the graph (K nodes, edges i-j) and each node's component."""
    if k_count > _SMALL_CLUSTER:
        adj = sp.coo_matrix((np.ones(i.size), (i, j)), shape=(k_count, k_count)).tocsr()
        n, label = csgraph.connected_components(adj, directed=False)
        return int(n), np.asarray(label, dtype=np.int64)
    root = np.arange(k_count)
    while True:  # every node takes the smallest root among its neighbours, then pointer jumping
        low = np.minimum(root[i], root[j])
        new = root.copy()
        np.minimum.at(new, i, low)
        np.minimum.at(new, j, low)
        new = new[new]
        if np.array_equal(new, root):
            break
        root = new
    roots, label = np.unique(root, return_inverse=True)
    return len(roots), np.asarray(label, dtype=np.int64)


def observable(links: ClusterLinks) -> npt.NDArray[np.bool_]:
    """UAVs whose inter-range component sees >= 3 distinct anchors in total."""
    _n, label = _components(links.n_uav, links.i_uav, links.j_uav)
    comp = label[links.a_uav]
    n_ranges = np.bincount(comp, minlength=_n)
    seen = np.zeros((_n, links.anchors.shape[0]), dtype=bool)
    seen[comp, links.a_anchor] = True
    n_distinct = seen.sum(axis=1)
    good = (n_ranges >= 3) & (n_distinct >= 3)
    return np.asarray(good[label], dtype=bool)


def cluster_residuals(x: FloatArray, links: ClusterLinks) -> FloatArray:
    """Normalised residuals ``(d - z) / sigma`` (L_a + L_i,) at ``x`` (K, 3) m, anchor ranges first."""
    da = np.linalg.norm(x[links.a_uav] - links.anchors[links.a_anchor], axis=1)
    di = np.linalg.norm(x[links.i_uav] - x[links.j_uav], axis=1)
    return np.concatenate([(da - links.a_range) / links.a_sigma, (di - links.i_range) / links.i_sigma])
