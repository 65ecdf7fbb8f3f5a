"""Joint cluster positioning: all K UAVs of one epoch solved together from anchor and inter-UAV ranges.

Problem
-------
Unknown ``x = [p_1; ...; p_K]`` (3K,), metres. Measurements: anchor ranges ``z_km = |p_k - a_m| + e`` and
inter-UAV ranges ``z_ij = |p_i - p_j| + e``, each with its own sigma. The cost is

    C(x) = sum_l rho( (d_l(x) - z_l) / sigma_l ),

with ``rho`` a robust loss (``l2`` gives least squares). It is minimised by Levenberg-Marquardt on the
normalised residuals, with IRLS weights ``w_l = rho'(u_l) / u_l`` refreshed every iteration.

Jacobian
--------
One block row per range, one 3-column block per UAV; ``u`` is the unit vector divided by sigma::

               p_1      p_2      p_3     ...   p_K
    z_1,a   [ u_1a^T    0        0       ...    0  ]     anchor range of UAV 1 to anchor a
    z_2,b   [  0      u_2b^T     0       ...    0  ]
      ...
    z_1,2   [ u_12^T  -u_12^T    0       ...    0  ]     inter-UAV range 1-2
    z_2,3   [  0       u_23^T  -u_23^T   ...    0  ]

``u_ka = (p_k - a) / (|p_k - a| sigma)``, ``u_ij = (p_i - p_j) / (|p_i - p_j| sigma)``. It is built once per
iteration from vectorised COO indices. The normal matrix ``H = J^T W J`` is block-sparse with the pattern of
the UAV neighbour graph, solved by a sparse LU (SuperLU) or, for large clusters, by conjugate gradients with a
3x3 block-Jacobi preconditioner. The per-UAV covariance is the 3x3 diagonal block of ``H^{-1}`` (the exact
marginal covariance in the Gaussian case; Cramer-Rao bound at the truth).

Gauge: a group of UAVs connected by inter-UAV ranges is located only when its anchor ranges together reach
at least three distinct anchors (locally observable; with exactly three the start must lie on the right side
of the anchors' plane); otherwise its UAVs come back NaN with status
``UNOBSERVABLE``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum, StrEnum
from typing import TypeVar

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla

from uwbswarm.coop._loss import DEFAULT_SCALE, Loss, as_loss, loss_rho, loss_weights
from uwbswarm.coop._normal import NormalEquations
from uwbswarm.errors import ConfigError, GeometryError

__all__ = [
    "ClusterFix",
    "ClusterLinks",
    "ClusterStatus",
    "CovarianceMode",
    "LinearSolver",
    "build_links",
    "cluster_jacobian",
    "cluster_residuals",
    "links_from_edges",
    "solve_cluster",
    "solve_cluster_links",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

# Direct (SuperLU) solves below this many unknowns in "auto" mode; CG above.
_DIRECT_MAX_UNKNOWNS = 900
_MIN_RANGE_M = 1e-9


class ClusterStatus(IntEnum):
    """Per-UAV outcome of a joint solve."""

    OK = 0
    NOT_CONVERGED = 1
    UNOBSERVABLE = 2


class CovarianceMode(StrEnum):
    """How per-UAV covariances are computed: ``exact`` blocks of H^-1, ``block`` (inverse of the UAV's own
    3x3 block of H: the covariance if its neighbours were known, cheap), or ``none`` (NaN)."""

    EXACT = "exact"
    BLOCK = "block"
    NONE = "none"


class LinearSolver(StrEnum):
    """Linear solver of the normal equations: ``direct`` (SuperLU), ``cg`` (block-Jacobi CG), ``auto``."""

    AUTO = "auto"
    DIRECT = "direct"
    CG = "cg"


_E = TypeVar("_E", bound=StrEnum)


def _enum(cls: type[_E], value: _E | str, what: str) -> _E:
    try:
        return cls(str(value).lower())
    except ValueError as err:
        valid = ", ".join(v.value for v in cls)
        raise ConfigError(f"unknown {what} {value!r}; expected one of {valid}") from err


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


@dataclass(frozen=True, slots=True)
class ClusterFix:
    """Result of one joint epoch solve.

    Attributes
    ----------
    positions : (K, 3) float, m
        NaN for unobservable UAVs.
    covariance : (K, 3, 3) float, m^2
        Per-UAV marginal covariance (see :class:`CovarianceMode`); NaN when not computed or unobservable.
    residuals_anchor : (K, M) float, m
        ``d - z`` per anchor range, NaN where no range.
    inter_edges : (L, 2) int
        The UAV pairs of the inter-UAV ranges used (as in :class:`ClusterLinks`).
    residuals_inter : (L,) float, m
        ``d - z`` per inter-UAV range of ``inter_edges``.
    weights_anchor, weights_inter : (K, M), (L,) float
        Final IRLS weights (1 for ``l2``; near 0 for ranges the robust loss rejected); NaN where no range.
    n_anchor, n_inter : (K,) int
        Anchor and inter-UAV ranges used per UAV.
    status : (K,) int
        :class:`ClusterStatus` codes.
    iterations : int
    converged : bool
    cost : float
        Final robust cost (dimensionless).
    """

    positions: FloatArray
    covariance: FloatArray
    residuals_anchor: FloatArray
    inter_edges: IntArray
    residuals_inter: FloatArray
    weights_anchor: FloatArray
    weights_inter: FloatArray
    n_anchor: IntArray
    n_inter: IntArray
    status: IntArray
    iterations: int
    converged: bool
    cost: float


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
    sigma: float | npt.ArrayLike = 0.1,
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
            sigma_inter = float(np.asarray(sigma)) if np.ndim(sigma) == 0 else 0.1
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
    sigma: float | npt.ArrayLike = 0.1,
    sigma_inter: float | npt.ArrayLike = 0.1,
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


def _diag_block_data(h: sp.csr_matrix | sp.bsr_matrix, k_count: int) -> FloatArray:
    """The 3x3 diagonal blocks of ``h`` as (K, 3, 3) (every diagonal block must be stored)."""
    b = h if isinstance(h, sp.bsr_matrix) and h.blocksize == (3, 3) else sp.bsr_matrix(h, blocksize=(3, 3))
    rows = np.repeat(np.arange(k_count), np.diff(b.indptr))
    blocks = np.asarray(b.data[b.indices == rows], dtype=np.float64)
    if blocks.shape[0] != k_count:
        raise np.linalg.LinAlgError("a diagonal block of the normal matrix is empty")
    return blocks


def _block_diag_inverse(h: sp.csr_matrix | sp.bsr_matrix, k_count: int) -> FloatArray:
    """Inverses of the 3x3 diagonal blocks of ``h`` as (K, 3, 3)."""
    return np.asarray(np.linalg.inv(_diag_block_data(h, k_count)), dtype=np.float64)


def _block_jacobi(h: sp.bsr_matrix, k_count: int) -> spla.LinearOperator:
    inv = _block_diag_inverse(h, k_count)
    return spla.aslinearoperator(_bsr_from_blocks(inv))


def _bsr_from_blocks(blocks: FloatArray) -> sp.bsr_matrix:
    k_count = blocks.shape[0]
    return sp.bsr_matrix(
        (blocks, np.arange(k_count), np.arange(k_count + 1)), shape=(3 * k_count, 3 * k_count)
    )


def _solve_normal(h: sp.bsr_matrix, g: FloatArray, k_count: int, solver: LinearSolver) -> FloatArray:
    use_direct = solver is LinearSolver.DIRECT or (
        solver is LinearSolver.AUTO and 3 * k_count <= _DIRECT_MAX_UNKNOWNS
    )
    if use_direct:
        hc = h.tocsc()
        hc.sum_duplicates()
        # H is symmetric positive definite: a symmetric fill-reducing order and no pivoting suit it.
        lu = spla.splu(hc, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0)
        return np.asarray(lu.solve(g), dtype=np.float64)
    # A relative residual of 1e-6 leaves a step error far below the range noise; LM iterates anyway.
    step, _info = spla.cg(h, g, rtol=1e-6, maxiter=300, M=_block_jacobi(h, k_count))
    return np.asarray(step, dtype=np.float64)


def _observable(links: ClusterLinks) -> npt.NDArray[np.bool_]:
    """UAVs whose inter-range component sees >= 3 distinct anchors in total."""
    k_count = links.n_uav
    adj = sp.coo_matrix(
        (np.ones(links.i_uav.size), (links.i_uav, links.j_uav)), shape=(k_count, k_count)
    ).tocsr()
    _n, label = csgraph.connected_components(adj, directed=False)
    comp = label[links.a_uav]
    n_ranges = np.bincount(comp, minlength=_n)
    seen = np.zeros((_n, links.anchors.shape[0]), dtype=bool)
    seen[comp, links.a_anchor] = True
    n_distinct = seen.sum(axis=1)
    good = (n_ranges >= 3) & (n_distinct >= 3)
    return np.asarray(good[label], dtype=bool)


def _robust_cost(u: FloatArray, loss: Loss, c: float) -> float:
    return float(np.sum(loss_rho(u, loss, c)))


def cluster_residuals(x: FloatArray, links: ClusterLinks) -> FloatArray:
    """Normalised residuals ``(d - z) / sigma`` (L_a + L_i,) at ``x`` (K, 3) m, anchor ranges first."""
    da = np.linalg.norm(x[links.a_uav] - links.anchors[links.a_anchor], axis=1)
    di = np.linalg.norm(x[links.i_uav] - x[links.j_uav], axis=1)
    return np.concatenate([(da - links.a_range) / links.a_sigma, (di - links.i_range) / links.i_sigma])


def solve_cluster(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    inter_ranges: npt.ArrayLike | None = None,
    *,
    x0: npt.ArrayLike,
    sigma: float | npt.ArrayLike = 0.1,
    sigma_inter: float | npt.ArrayLike | None = None,
    loss: Loss | str = Loss.L2,
    loss_scale: float | None = None,
    max_iter: int = 30,
    tol: float = 1e-9,
    covariance: CovarianceMode | str = CovarianceMode.EXACT,
    linear_solver: LinearSolver | str = LinearSolver.AUTO,
) -> ClusterFix:
    """Solve the positions of K UAVs of one epoch jointly (sparse Levenberg-Marquardt, IRLS robust loss).

    Parameters
    ----------
    anchors : (M, 3) float, m
    ranges : (K, M) float, m
        Anchor-UAV ranges, NaN where missing.
    inter_ranges : (K, K) float, m, optional
        UAV-UAV ranges, NaN where missing (see :func:`build_links` for the pair convention). For large
        clusters use :func:`links_from_edges` and :func:`solve_cluster_links`.
    x0 : (K, 3) float, m
        Starting positions (previous epoch, or per-UAV fixes; see :func:`uwbswarm.coop.initial_positions`).
        Non-finite rows are replaced by the mean of the finite ones.
    sigma, sigma_inter : float or (K, M) / (K, K) float, m
        Range standard deviations.
    loss : {"l2", "huber", "cauchy", "tukey"}
    loss_scale : float, optional
        Loss constant in units of sigma (default: the 95 %-efficiency value of the loss).
    max_iter : int
        Maximum LM iterations (each one a Jacobian, a weight refresh and a sparse solve).
    tol : float, m
        Converged when the step is below ``tol`` (max-norm over all coordinates).
    covariance : {"exact", "block", "none"}
    linear_solver : {"auto", "direct", "cg"}

    Returns
    -------
    ClusterFix
    """
    links = build_links(anchors, ranges, inter_ranges, sigma=sigma, sigma_inter=sigma_inter)
    return solve_cluster_links(
        links,
        x0=x0,
        loss=loss,
        loss_scale=loss_scale,
        max_iter=max_iter,
        tol=tol,
        covariance=covariance,
        linear_solver=linear_solver,
    )


def solve_cluster_links(
    links: ClusterLinks,
    *,
    x0: npt.ArrayLike,
    loss: Loss | str = Loss.L2,
    loss_scale: float | None = None,
    max_iter: int = 30,
    tol: float = 1e-9,
    covariance: CovarianceMode | str = CovarianceMode.EXACT,
    linear_solver: LinearSolver | str = LinearSolver.AUTO,
) -> ClusterFix:
    """:func:`solve_cluster` on ranges already collected by :func:`build_links` / :func:`links_from_edges`."""
    lossv = as_loss(loss)
    cov_mode = _enum(CovarianceMode, covariance, "covariance mode")
    solver = _enum(LinearSolver, linear_solver, "linear solver")
    if max_iter < 0:
        raise ConfigError(f"max_iter is {max_iter}; expected >= 0")
    c = DEFAULT_SCALE[lossv] if loss_scale is None else float(loss_scale)
    if c <= 0:
        raise ConfigError(f"loss_scale is {c}; expected > 0")
    k_count = links.n_uav
    x = np.array(x0, dtype=np.float64, copy=True)
    if x.shape != (k_count, 3):
        raise GeometryError(f"x0 has shape {x.shape}; expected ({k_count}, 3)")
    bad_rows = ~np.all(np.isfinite(x), axis=1)
    if np.all(bad_rows):
        x[:] = links.anchors.mean(axis=0)
    elif np.any(bad_rows):
        x[bad_rows] = x[~bad_rows].mean(axis=0)
    obs = _observable(links)
    # Jitter coincident starts: a zero-length inter-UAV vector has no direction.
    if links.i_uav.size:
        same = np.linalg.norm(x[links.i_uav] - x[links.j_uav], axis=1) < 1e-6
        if np.any(same):
            x[links.j_uav[same]] += 1e-3 * np.array([1.0, 0.7, 0.3])
    # Unobservable UAVs get a unit prior on their start so H stays invertible; they are reported NaN.
    prior = np.repeat(np.where(obs, 0.0, 1.0), 3)
    lam = 1e-4
    converged = False
    it = 0
    ne = NormalEquations(
        links.anchors,
        links.a_uav,
        links.a_anchor,
        links.a_range,
        links.a_sigma,
        links.i_uav,
        links.j_uav,
        links.i_range,
        links.i_sigma,
        k_count,
    )
    slot = ne.diag_slot
    u, ga, gi = ne.gradients(x)
    w = loss_weights(u, lossv, c)
    cost = _robust_cost(u, lossv, c)
    while it < max_iter:
        it += 1
        data, g = ne.assemble(u, ga, gi, w)
        diag = np.einsum("kii->ki", data[slot]).ravel()
        accepted = False
        step = np.zeros(3 * k_count)
        for _ in range(8):
            # Marquardt damping: (H + lambda diag(H)) dx = -g
            damped = data.copy()
            damped[slot, np.arange(3)[:, None], np.arange(3)[:, None]] += (
                (lam * diag + prior + 1e-12).reshape(k_count, 3).T
            )
            step = _solve_normal(ne.matrix(damped), -g, k_count, solver)
            x_new = x + step.reshape(k_count, 3)
            cost_new = _robust_cost(ne.residuals(x_new), lossv, c)
            if cost_new <= cost:
                accepted = True
                break
            lam *= 10.0
        small = step.size == 0 or float(np.max(np.abs(step))) < tol
        if not accepted:
            converged = small or cost == 0.0
            break
        x = x_new
        u, ga, gi = ne.gradients(x)
        cost = _robust_cost(u, lossv, c)
        w = loss_weights(u, lossv, c)
        lam = max(lam / 10.0, 1e-9)
        if small:
            converged = True
            break
    data, _g = ne.assemble(u, ga, gi, w)
    cov = _covariances(ne.matrix(data), k_count, obs, cov_mode)
    return _pack(links, x, u, w, cov, obs, it, converged, cost)


def _covariances(
    hb: sp.bsr_matrix, k_count: int, obs: npt.NDArray[np.bool_], mode: CovarianceMode
) -> FloatArray:
    cov = np.full((k_count, 3, 3), np.nan)
    if mode is CovarianceMode.NONE or not np.any(obs):
        return cov
    if mode is CovarianceMode.BLOCK:
        raw = _diag_block_data(hb, k_count)
        raw[~obs] = np.eye(3)
        try:
            blocks = np.linalg.inv(raw)
        except np.linalg.LinAlgError:
            return cov
        cov[obs] = blocks[obs]
        return cov
    h = hb.tocsr()
    h.sum_duplicates()
    idx = np.repeat(np.nonzero(obs)[0] * 3, 3) + np.tile(np.arange(3), int(obs.sum()))
    hs = h[idx][:, idx]
    n_obs = int(obs.sum())
    try:
        if n_obs <= 400:
            blocks = _diag_blocks(np.linalg.inv(hs.toarray()), n_obs)
        else:
            lu = spla.splu(hs.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0)
            blocks = np.empty((n_obs, 3, 3))
            chunk = 300
            for s0 in range(0, n_obs, chunk):
                s1 = min(n_obs, s0 + chunk)
                rhs = np.zeros((3 * n_obs, 3 * (s1 - s0)))
                rhs[np.arange(3 * s0, 3 * s1), np.arange(3 * (s1 - s0))] = 1.0
                sol = lu.solve(rhs)
                for q in range(s1 - s0):
                    k = s0 + q
                    blocks[k] = sol[3 * k : 3 * k + 3, 3 * q : 3 * q + 3]
    except (np.linalg.LinAlgError, RuntimeError):
        return cov
    cov[obs] = blocks
    return cov


def _diag_blocks(full: FloatArray, k_count: int) -> FloatArray:
    idx = np.arange(k_count)[:, None, None] * 3
    r_ = idx + np.arange(3)[None, :, None]
    c_ = idx + np.arange(3)[None, None, :]
    return np.asarray(full[r_, c_], dtype=np.float64)


def _pack(
    links: ClusterLinks,
    x: FloatArray,
    u: FloatArray,
    w: FloatArray,
    cov: FloatArray,
    obs: npt.NDArray[np.bool_],
    it: int,
    converged: bool,
    cost: float,
) -> ClusterFix:
    k_count, m_count = links.n_uav, links.anchors.shape[0]
    la = links.a_uav.size
    res_a = np.full((k_count, m_count), np.nan)
    wa = np.full((k_count, m_count), np.nan)
    res_a[links.a_uav, links.a_anchor] = u[:la] * links.a_sigma
    wa[links.a_uav, links.a_anchor] = w[:la]
    n_anchor = np.bincount(links.a_uav, minlength=k_count).astype(np.int64)
    n_inter = np.bincount(links.i_uav, minlength=k_count) + np.bincount(links.j_uav, minlength=k_count)
    ok_code = ClusterStatus.OK if converged else ClusterStatus.NOT_CONVERGED
    status = np.where(obs, int(ok_code), int(ClusterStatus.UNOBSERVABLE)).astype(np.int64)
    return ClusterFix(
        positions=np.where(obs[:, None], x, np.nan),
        covariance=cov,
        residuals_anchor=res_a,
        inter_edges=np.stack([links.i_uav, links.j_uav], axis=1),
        residuals_inter=u[la:] * links.i_sigma,
        weights_anchor=wa,
        weights_inter=w[la:].copy(),
        n_anchor=n_anchor,
        n_inter=n_inter.astype(np.int64),
        status=status,
        iterations=it,
        converged=converged,
        cost=cost,
    )
