"""The model of a network calibration: parameters, residuals, Jacobian, gauge, start and fit.

Each link l between nodes a and b has a mean range m_l with standard error s_l; the model is::

    m_l = |p_a - p_b| + delta_a + delta_b + e_l,    e_l ~ N(0, s_l^2 + tau^2)

The free parameters are the node coordinates the gauge leaves free (:func:`_gauge_fixed`) then the delays
(one per node, one common, or none: :class:`DelayModel`), in the order :func:`_layout` gives. The whitened
residual of link l is w_l e_l with w_l = 1 / sqrt(s_l^2 + tau^2); its Jacobian row holds -w_l u_l^T at p_a,
+w_l u_l^T at p_b (u_l the unit vector from b to a) and -w_l at delta_a and delta_b (:func:`_jacobian`).

:func:`_fit` minimises the sum of rho(w_l e_l) by a trust-region least-squares solve, with rho quadratic
(the final fit), soft-L1, or the one-sided Cauchy loss of the robust passes (:func:`_long_cauchy`);
:func:`_mds` gives the start, :func:`_to_gauge` moves a layout into the gauge, :func:`_null_nodes` names
the nodes the Jacobian does not determine and :func:`_tau` estimates the scatter between links. The robust
solve built on them is :mod:`uwbswarm.calibration.network_robust`; the public API is
:mod:`uwbswarm.calibration.network`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares

from uwbswarm.arrays import BoolArray, FloatArray, IntArray
from uwbswarm.calibration.links import LinkMeans
from uwbswarm.choice import Choice
from uwbswarm.estimate import MAX_STATED_BIAS_M

__all__ = ["DENSE_PARAMS", "FINAL_LOSS", "MAX_DELAY_M", "MDS_PASSES", "RANK_TOL", "ROBUST_LOSS", "DelayModel"]

#: Singular values of the whitened Jacobian below this fraction of the largest span its null space.
RANK_TOL = 1e-9
#: Passes of the missing-link MDS (each replaces missing distances by the current layout's).
MDS_PASSES = 30
FINAL_LOSS = "linear"
#: Loss of the robust passes: Cauchy's rho(z) = log(1 + z²) on the long side, which redescends, so a link
#: many sigmas long (an NLOS link reads decimetres long against a link mean known to millimetres) stops
#: pulling the fit at all, which soft-L1 (whose pull saturates but stays) does not give; quadratic on the
#: short side, where no NLOS link lies (:func:`_long_cauchy`).
ROBUST_LOSS = "long_cauchy"
#: Largest delay magnitude a node may take, m: the bound on any stated bias
#: (:data:`uwbswarm.estimate.MAX_STATED_BIAS_M`, ten times the biases of uncalibrated radios); a node that
#: needs more is not determined by its links.
MAX_DELAY_M = MAX_STATED_BIAS_M
#: Parameters up to which the fit uses a dense Jacobian and the exact trust-region step.
DENSE_PARAMS = 600


class DelayModel(Choice):
    """Which delays are estimated: one per ``node``, one ``common`` to every node (half the bias every
    range shares), ``none``, or ``auto`` (the default): per node only when that fits the links
    significantly better than a common one (:func:`_choose_delays`)."""

    __label__ = "delay model"

    AUTO = "auto"
    NODE = "node"
    COMMON = "common"
    NONE = "none"


@dataclass(frozen=True, slots=True)
class _Layout:
    """Which parameters are free: coordinates ``index`` (N, D) (-1 where fixed by the gauge), delays."""

    index: IntArray
    delay_index: IntArray  # (N,), -1 without delays
    n_params: int


def _links_needed(dim: int, delays: DelayModel) -> int:
    """Fewest links that can place a node: its D coordinates, and its own delay with one per node."""
    return dim + (1 if delays is DelayModel.NODE else 0)


def _layout(n: int, dim: int, fixed: BoolArray, delays: DelayModel, active: BoolArray) -> _Layout:
    index = np.full((n, dim), -1, dtype=np.int64)
    free = ~fixed & active[:, None]
    index[free] = np.arange(int(free.sum()))
    k = int(free.sum())
    delay_index = np.full(n, -1, dtype=np.int64)
    if delays is DelayModel.NODE:
        delay_index[active] = k + np.arange(int(active.sum()))
        k += int(active.sum())
    elif delays is DelayModel.COMMON:
        delay_index[active] = k
        k += 1
    return _Layout(index, delay_index, k)


def _unpack(theta: FloatArray, base: FloatArray, lay: _Layout) -> tuple[FloatArray, FloatArray]:
    x = base.copy()
    sel = lay.index >= 0
    x[sel] = theta[lay.index[sel]]
    d = np.zeros(len(base))
    has = lay.delay_index >= 0
    d[has] = theta[lay.delay_index[has]]
    return x, d


def _pack(x: FloatArray, d: FloatArray, lay: _Layout) -> FloatArray:
    theta = np.zeros(lay.n_params)
    sel = lay.index >= 0
    theta[lay.index[sel]] = x[sel]
    has = lay.delay_index >= 0
    theta[lay.delay_index[has]] = d[has]
    return theta


def _residual(x: FloatArray, d: FloatArray, a: IntArray, b: IntArray, m: FloatArray) -> FloatArray:
    """e_l = m_l - |p_a - p_b| - delta_a - delta_b (m)."""
    return np.asarray(m - np.linalg.norm(x[a] - x[b], axis=1) - d[a] - d[b], dtype=np.float64)


def _link_sd(s: FloatArray, tau: float) -> FloatArray:
    """Standard deviation sqrt(s_l² + tau²) of each link's residual (m): its mean's own error and the
    scatter between links; the whitening weight w_l is its inverse."""
    return np.asarray(np.sqrt(s**2 + tau**2), dtype=np.float64)


def _jacobian(x: FloatArray, a: IntArray, b: IntArray, w: FloatArray, lay: _Layout) -> sp.csr_matrix:
    """Sparse Jacobian (L, P) of the whitened residuals w_l e_l.

    Row l holds -u_l^T at p_a, +u_l^T at p_b (u_l the unit vector from b to a) and -1 at delta_a and
    delta_b, times w_l; columns of gauge-fixed coordinates are left out.
    """
    dim = x.shape[1]
    diff = x[a] - x[b]
    u = diff / np.maximum(np.linalg.norm(diff, axis=1), 1e-12)[:, None]
    rows, cols, vals = [], [], []
    ell = np.arange(len(a))
    for node, sign in ((a, -1.0), (b, 1.0)):
        for k in range(dim):
            c = lay.index[node, k]
            ok = c >= 0
            rows.append(ell[ok])
            cols.append(c[ok])
            vals.append(sign * u[ok, k] * w[ok])
        c = lay.delay_index[node]
        ok = c >= 0
        rows.append(ell[ok])
        cols.append(c[ok])
        vals.append(-w[ok])
    return sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(len(a), lay.n_params)
    )


def _gauge_fixed(n: int, dim: int, gauge: tuple[int, ...]) -> BoolArray:
    """Coordinates the ``nodes`` gauge fixes: all of a; y (and z) of b; z of c (3-D)."""
    fixed = np.zeros((n, dim), dtype=bool)
    fixed[gauge[0]] = True
    fixed[gauge[1], 1:] = True
    if dim == 3:
        fixed[gauge[2], 2] = True
    return fixed


def _choose_gauge(x: FloatArray, active: BoolArray, asked: tuple[int, ...] | None) -> tuple[int, ...]:
    """(a, b, c[, d]): the asked nodes, else the first two active nodes and the first that makes a
    triangle of at least a tenth of the best; d (3-D) is the active node farthest off a, b, c's plane."""
    act = [int(i) for i in np.flatnonzero(active)]
    dim = x.shape[1]
    if asked is not None:
        g = list(asked)
    else:
        a, b = act[0], act[1]
        area = np.array([_area(x[a], x[b], x[i]) for i in act])
        area[[act.index(a), act.index(b)]] = 0.0
        c = act[int(np.flatnonzero(area >= 0.1 * area.max())[0])] if area.max() > 0 else act[2]
        g = [a, b, c]
    if dim == 3 and len(g) < 4:
        normal = np.cross(x[g[1]] - x[g[0]], x[g[2]] - x[g[0]])
        off = np.abs((x[act] - x[g[0]]) @ normal)
        off[[act.index(i) for i in g[:3]]] = -1.0
        g.append(act[int(np.argmax(off))])
    return tuple(g[: (4 if dim == 3 else 3)])


def _area(p: FloatArray, q: FloatArray, r: FloatArray) -> float:
    u, v = q - p, r - p
    if len(u) == 2:
        return float(abs(u[0] * v[1] - u[1] * v[0]))
    return float(np.linalg.norm(np.cross(u, v)))


def _to_gauge(x: FloatArray, g: tuple[int, ...]) -> FloatArray:
    """Move a layout into the gauge: a at 0, b on +x, c at y > 0, d at z > 0 (a rotation and, where the
    signs ask for it, a reflection)."""
    dim = x.shape[1]
    y = x - x[g[0]]
    e1 = y[g[1]] / np.linalg.norm(y[g[1]])
    if dim == 2:
        e2 = np.array([-e1[1], e1[0]])
        rot = np.stack([e1, e2])
    else:
        v = y[g[2]] - (y[g[2]] @ e1) * e1
        e2 = v / np.linalg.norm(v)
        rot = np.stack([e1, e2, np.cross(e1, e2)])
    out = y @ rot.T
    if out[g[2], 1] < 0:
        out[:, 1] *= -1.0
    if dim == 3 and out[g[3], 2] < 0:
        out[:, 2] *= -1.0
    # The coordinates the gauge fixes are 0 by definition (rounding left -7e-17 and -0.0 in the tables).
    out[g[0]] = 0.0
    out[g[1], 1:] = 0.0
    if dim == 3:
        out[g[2], 2] = 0.0
    return np.asarray(out, dtype=np.float64)


def _mds(n: int, links: LinkMeans, active: BoolArray, dim: int) -> FloatArray:
    """Classical MDS of the link means in ``dim`` dimensions: (N, dim) coordinates.

    A missing link starts at its shortest path through the network and is then replaced by the distance of
    the current layout, MDS_PASSES times (shortest paths overestimate, and bend the layout).
    """
    from scipy.sparse.csgraph import shortest_path

    w = sp.csr_matrix((links.mean, (links.a, links.b)), shape=(n, n))
    dist = shortest_path(w, directed=False)
    idx = np.flatnonzero(active)
    k = len(idx)
    measured = np.zeros((n, n), bool)
    measured[links.a, links.b] = measured[links.b, links.a] = True
    measured = measured[np.ix_(idx, idx)] | np.eye(k, dtype=bool)
    d = dist[np.ix_(idx, idx)]
    d[~np.isfinite(d)] = np.nanmax(np.where(np.isfinite(d), d, np.nan))
    centre = np.eye(k) - 1.0 / k
    top = min(dim, k)
    y = np.zeros((k, top))
    for _ in range(MDS_PASSES if not measured.all() else 1):
        gram = -0.5 * centre @ d**2 @ centre
        vals, vecs = np.linalg.eigh(gram)
        order = np.argsort(vals)[::-1][:top]
        y = vecs[:, order] * np.sqrt(np.clip(vals[order], 0.0, None))
        fitted = np.linalg.norm(y[:, None] - y[None], axis=-1)
        d = np.where(measured, d, fitted)
    x = np.zeros((n, dim))
    x[idx, :top] = y
    return x


def _chi2(x: FloatArray, d: FloatArray, links: LinkMeans, kept: BoolArray, tau: float) -> float:
    """Chi-square of the ``kept`` links (L,) bool of layout x, delays d, at the scatter tau."""
    e = _residual(x, d, links.a[kept], links.b[kept], links.mean[kept])
    return float(np.sum((e / _link_sd(links.std_error[kept], tau)) ** 2))


def _tau(e: FloatArray, s: FloatArray, redundancy: float, *, robust: bool = True) -> float:
    """Scatter tau >= 0 beyond the links' own errors: median(e² / (s² + tau²)) / redundancy share equals
    the median of chi-square(1), 0.4549 (the MAD rule on whitened residuals); or, not ``robust``, their mean
    equals 1 (the chi-square of the fit equals its degrees of freedom)."""
    target = (0.4549 if robust else 1.0) * redundancy
    centre = np.median if robust else np.mean

    def stat(tau: float) -> float:
        return float(centre(e**2 / (s**2 + tau**2)))

    if len(e) == 0 or stat(0.0) <= target:
        return 0.0
    lo, hi = 0.0, float(np.max(np.abs(e))) + 1e-9
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stat(mid) > target else (lo, mid)
    return 0.5 * (lo + hi)


def _long_cauchy_cost(z: FloatArray) -> FloatArray:
    """:func:`_long_cauchy`'s g², without its derivative: z² where a link reads short, log(1 + z²) long."""
    return np.asarray(np.where(z > 0, np.log1p(z**2), z**2), dtype=np.float64)


def _long_cauchy(z: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The one-sided robust residual g(z) and its derivative g'(z): g = z where a link reads short
    (quadratic cost: no path is shorter than the direct one), g = sqrt(log(1 + z²)) where it reads long
    (Cauchy's cost log(1 + z²): an NLOS link stops pulling). g'(z) = z / ((1 + z²) g) -> 1 at z = 0."""
    pos = z > 0
    zp = np.where(pos, z, 1.0)
    g = np.sqrt(np.log1p(zp**2))
    small = zp < 1e-4
    dg = np.where(small, 1.0, zp / ((1.0 + zp**2) * np.where(small, 1.0, g)))
    return np.where(pos, g, z), np.where(pos, dg, 1.0)


def _fit(
    base: FloatArray,
    d0: FloatArray,
    lay: _Layout,
    a: IntArray,
    b: IntArray,
    m: FloatArray,
    w: FloatArray,
    loss: str,
) -> tuple[FloatArray, FloatArray]:
    theta0 = _pack(base, d0, lay)
    # Delays are bounded: a node far away with a large negative delay fits its ranges almost as a plane
    # wave would, a valley the fit could otherwise run down to infinity.
    hi = np.full(lay.n_params, np.inf)
    has = lay.delay_index >= 0
    hi[lay.delay_index[has]] = MAX_DELAY_M
    theta0 = np.clip(theta0, -0.999 * hi, 0.999 * hi)

    one_sided = loss == ROBUST_LOSS

    def fun(theta: FloatArray) -> FloatArray:
        x, d = _unpack(theta, base, lay)
        z = _residual(x, d, a, b, m) * w
        return _long_cauchy(z)[0] if one_sided else z

    # A network of tens of nodes has a small Jacobian: the exact trust-region solve converges in a few
    # steps; large ones keep it sparse and solve each step by LSMR.
    dense = lay.n_params <= DENSE_PARAMS

    def jac(theta: FloatArray) -> sp.csr_matrix | FloatArray:
        x, d = _unpack(theta, base, lay)
        j = _jacobian(x, a, b, w, lay)
        if one_sided:
            j = sp.diags(_long_cauchy(_residual(x, d, a, b, m) * w)[1]) @ j
        return j.toarray() if dense else j.tocsr()

    res = least_squares(
        fun,
        theta0,
        jac=jac,
        method="trf",
        loss="linear" if one_sided else loss,
        f_scale=1.0,
        x_scale="jac",
        tr_solver="exact" if dense else "lsmr",
        bounds=(-hi, hi),
        xtol=1e-12,
        ftol=1e-12,
        gtol=1e-12,
        max_nfev=200,
    )
    return _unpack(np.asarray(res.x, dtype=np.float64), base, lay)


def _null_nodes(j: FloatArray, lay: _Layout) -> BoolArray:
    """Nodes with a parameter in the null space of the Jacobian (N,)."""
    n = lay.index.shape[0]
    if lay.n_params == 0:
        return np.zeros(n, bool)
    _, s, vt = np.linalg.svd(j, full_matrices=True)
    s_full = np.zeros(lay.n_params)
    s_full[: len(s)] = s
    null = vt[s_full <= RANK_TOL * max(float(s_full.max()), 1e-300)]
    if len(null) == 0:
        return np.zeros(n, bool)
    weight = np.sum(null**2, axis=0)
    out = np.zeros(n, bool)
    for i in range(n):
        cols = [
            *lay.index[i][lay.index[i] >= 0].tolist(),
            *([lay.delay_index[i]] if lay.delay_index[i] >= 0 else []),
        ]
        out[i] = bool(cols) and float(weight[cols].max()) > 1e-6
    return out
