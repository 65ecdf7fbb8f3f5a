"""Anchor positions and per-node delays from inter-node ranges: a static network surveys itself.

Each link l between nodes a and b has a robust mean range m_l with standard error s_l
(:mod:`uwbswarm.calibration.links`). The model is::

    m_l = |p_a - p_b| + delta_a + delta_b + e_l,    e_l ~ N(0, s_l^2 + tau^2)

with the positions p (D = 2 or 3 coordinates), one delay delta per node (the antenna and processing delays
every two-way range of that radio carries) and tau the scatter between links beyond their own noise
(antenna patterns, multipath that is steady over the recording), estimated from the residuals. The ranges
fix the layout only up to a rigid motion and a reflection, so a gauge is chosen:

* ``nodes`` (default): node a at the origin, node b on +x, node c in the xy-plane with y > 0 and, in 3-D,
  the first node off that plane at z > 0: those coordinates are not estimated;
* surveyed points: the same solve, then the rigid motion (and, if it fits better, the reflection) that best
  maps the nodes with a surveyed position onto them (Kabsch). The survey resolves the reflection.

The solve:

1. classical multidimensional scaling (MDS) of the link means (a missing link by its shortest path through
   the network) gives the start; when no dimension is asked for, both are solved and 3-D is kept only when it
   determines every node and lowers the chi-square significantly (:func:`_choose_dim`);
2. a robust trust-region least-squares fit (``scipy.optimize.least_squares``, sparse Jacobian; the trust
   region takes the place of Levenberg-Marquardt's damping): plain, then soft-L1 at the default range
   sigma, then passes of a one-sided Cauchy loss (quadratic where a link reads short, log(1 + z²) where
   it reads long: NLOS only lengthens a range) with tau from the residuals (MAD, with the redundancy) but
   never below half the last pass's (graduated non-convexity), until tau settles. Each pass tries every
   node at the best place of a grid and of the points where pairs (triples in 3-D) of its links meet. With
   per-node delays the layout is first found with one common delay;
3. links the robust fit leaves beyond the rejection limits are the first suspects; then data snooping on
   plain least squares of the kept links: the worst studentised residual beyond the limits is rejected, or
   else the rejected link the kept ones predict within them is taken back, one link at a time. The limits
   are one-sided Bonferroni points (:func:`reject_limits`: a good link of a network is lost once in
   1 / REJECT_ALPHA_LONG calibrations; a short link needs ten times more), and tau is the kept links'
   chi-square scatter. Then a consensus step over every link (:func:`_consensus`, a one-sided MSAC cost)
   moves a node that a minimal set of its links puts where more links fit, and step 3 runs again. The
   final fit is plain least squares on the kept links, so it keeps the full efficiency on clean data;
4. what the links do not determine is reported rather than guessed: a node with fewer than D (+ 1 with
   delays) links, or in the null space of the Jacobian, is left out (positions NaN); a node whose links all
   come from nodes on one line (2-D) or plane (3-D), so that its mirror image across them fits the ranges
   within :data:`FLIP_CHI2`, is flagged flip-ambiguous; and the global reflection the gauge picked is said.

The covariance of each node is the inverse Fisher information of the final fit in the chosen gauge (the
gauge's fixed coordinates have zero variance by construction) with the estimated tau.

With range times, nodes that move are found first (:mod:`uwbswarm.calibration.motion`) and only the ranges
from before their motion enter the link means: the layout is the one at the start. Ranges that are not
finite, not positive or beyond the rated range are left out and counted.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
from scipy.optimize import least_squares

from uwbswarm.arrays import BoolArray, FloatArray, IntArray
from uwbswarm.calibration.links import MAX_RANGE_M, LinkMeans, link_means, usable
from uwbswarm.choice import Choice
from uwbswarm.errors import ConfigError, GeometryError
from uwbswarm.estimate import DEFAULT_SIGMA_M

if TYPE_CHECKING:
    import pandas as pd

    from uwbswarm.io.biases import RangeBiases
    from uwbswarm.io.tables import Anchors, InterRangeTable

log = logging.getLogger(__name__)

__all__ = [
    "FLIP_CHI2",
    "REJECT_ALPHA_LONG",
    "REJECT_ALPHA_SHORT",
    "REJECT_Z",
    "DelayModel",
    "NetworkCalibration",
    "calibrate_anchors",
    "calibrate_network",
    "network_fisher",
    "reject_limits",
]

#: Chance that a network of good links loses one of them to the test for links that read long (the
#: family-wise level, split over the links: Bonferroni). One-sided, because NLOS and multipath only ever
#: lengthen a range (Baarda's data snooping, with the level per network rather than per link: a
#: calibration runs once, and a good link lost is a link of information thrown away).
REJECT_ALPHA_LONG = 1e-3
#: The same for links that read short: no path is shorter than the direct one, so only a gross fault reads
#: short; ten times rarer.
REJECT_ALPHA_SHORT = 1e-4
#: Two-sided 0.1 % point of the normal (the level of the flip test below).
REJECT_Z = 3.29
#: A node's mirror image across its neighbours' line or plane counts as fitting when it raises the link
#: chi-square by less than this (the 0.1 % level, one degree of freedom: 3.29²).
FLIP_CHI2 = REJECT_Z**2
#: Singular values of the whitened Jacobian below this fraction of the largest span its null space.
RANK_TOL = 1e-9
#: Passes of the missing-link MDS (each replaces missing distances by the current layout's).
MDS_PASSES = 30
#: Grid points per axis of the relocation search (a 40 x 40 grid puts a point within 1.8 % of the layout's
#: extent of any place: inside the basin of the true place for the least-squares fit that follows).
RELOCATE_GRID = 40
FINAL_LOSS = "linear"
#: Loss of the robust passes: Cauchy's rho(z) = log(1 + z²) on the long side, which redescends, so a link
#: many sigmas long (an NLOS link reads decimetres long against a link mean known to millimetres) stops
#: pulling the fit at all, which soft-L1 (whose pull saturates but stays) does not give; quadratic on the
#: short side, where no NLOS link lies (:func:`_long_cauchy`).
ROBUST_LOSS = "long_cauchy"
#: Most robust passes, each at the scatter tau the previous one left, or half the previous tau if that is
#: more (tau shrinks as the far links lose their weight: from 0.1 m to the millimetre of a long link's mean
#: in 7 halvings; it settles within a few more).
ROBUST_PASSES = 16
#: A consensus move must lower the MSAC cost by this much (one unit of chi-square; a link fewer among the
#: outliers lowers it by the long limit squared, 15.8 for 28 links).
CONSENSUS_GAIN = 1.0
#: Cap of the MSAC cost of a link that reads short, in sigmas (ten: beyond any noise, a gross fault).
SHORT_CAP = 10.0
#: Most updates of tau in a row before the link tests go on at the tau they have.
TAU_UPDATES = 5
#: Places per node the consensus step refits from (the best few of the points its links' minimal sets give:
#: with a few NLOS links among a node's links most minimal sets are clean, and the best ones are).
CONSENSUS_TRIES = 2
#: Largest delay magnitude a node may take, m: ten times the biases of uncalibrated radios (a few
#: decimetres); a node that needs more is not determined by its links.
MAX_DELAY_M = 3.0
#: Parameters up to which the fit uses a dense Jacobian and the exact trust-region step.
DENSE_PARAMS = 600
#: Most links rejected, as a share of the links (beyond it the data, not a few links, are wrong).
MAX_REJECT_SHARE = 0.25


@dataclass(frozen=True, slots=True)
class NetworkCalibration:
    """What :func:`calibrate_network` returns (node indices as given; ids in the table-level wrapper).

    Attributes
    ----------
    positions : (N, 3) float64, m
        Node positions in the gauge (z = 0 in 2-D); NaN for a node the links do not determine.
    covariance : (N, 3, 3) float64, m²
        Their covariance in the gauge (NaN where not determined; the z variance is NaN in 2-D).
    delays : (N,) float64, m
        Per-node delays (0 when not estimated; NaN where not determined).
    delay_sigma : (N,) float64, m
    dim : int
        2 or 3.
    gauge : tuple of int
        The gauge nodes (a, b, c[, d]) of the solve.
    aligned : bool
        Whether the result was moved onto surveyed points.
    reflected : bool
        Whether that alignment needed a reflection of the solve's frame.
    determined : (N,) bool
    flip_ambiguous : (N,) bool
        Nodes whose mirror image across their neighbours fits the ranges as well.
    link_a, link_b : (L,) int64
        Every link (node indices).
    link_mean, link_residual : (L,) float64, m
        Its mean range and the residual of the fit (NaN for links of undetermined nodes).
    link_std_error : (L,) float64, m
    rejected : (L,) bool
        Links rejected as outliers.
    tau : float, m
        Scatter between links beyond their own noise, estimated.
    rms_m : float
        RMS residual of the kept links.
    alignment_rms_m : float
        RMS distance to the surveyed points after the alignment (NaN without).
    moving : (N,) bool
        Nodes found moving (:mod:`uwbswarm.calibration.motion`): only their ranges from before the motion
        are used, so their positions are those at the start.
    moved_at : (N,) float64, s
        When each moving node started moving (the range table's clock); NaN for the others.
    link_cut : (L,) float64, s
        Time from which a link's ranges were left out (a node of it moved); inf for a link used whole.
    ranges_left_out : int
        Ranges not finite, not positive or beyond MAX_RANGE_M: left out before anything else.
    ids : (N,) int64
        Node ids (the indices unless the table-level :func:`calibrate_anchors` named them).
    notes : list of str
        What was decided and why, as sentences.
    """

    ids: IntArray
    positions: FloatArray
    covariance: FloatArray
    delays: FloatArray
    delay_sigma: FloatArray
    dim: int
    gauge: tuple[int, ...]
    aligned: bool
    reflected: bool
    determined: BoolArray
    flip_ambiguous: BoolArray
    link_a: IntArray
    link_b: IntArray
    link_mean: FloatArray
    link_residual: FloatArray
    link_std_error: FloatArray
    rejected: BoolArray
    tau: float
    rms_m: float
    alignment_rms_m: float
    notes: list[str] = field(default_factory=list)
    moving: BoolArray = field(default_factory=lambda: np.zeros(0, bool))
    moved_at: FloatArray = field(default_factory=lambda: np.zeros(0))
    link_cut: FloatArray = field(default_factory=lambda: np.zeros(0))
    ranges_left_out: int = 0

    @property
    def sigma(self) -> FloatArray:
        """(N, 3) standard deviation of each coordinate, m."""
        return np.sqrt(np.clip(np.diagonal(self.covariance, axis1=1, axis2=2), 0.0, None))

    def anchors_frame(self) -> pd.DataFrame:
        """The anchors table of the determined nodes: anchor_id (node id), x, y, z, sigma_x, sigma_y,
        sigma_z (m), cov_xy, cov_xz, cov_yz (m²), delay_m, flip_ambiguous."""
        import pandas as pd

        ok = self.determined
        c = self.covariance[ok]
        s = self.sigma[ok]
        return pd.DataFrame(
            {
                "anchor_id": self.ids[ok],
                "x": self.positions[ok, 0],
                "y": self.positions[ok, 1],
                "z": self.positions[ok, 2],
                "sigma_x": s[:, 0],
                "sigma_y": s[:, 1],
                "sigma_z": s[:, 2],
                "cov_xy": c[:, 0, 1],
                "cov_xz": c[:, 0, 2],
                "cov_yz": c[:, 1, 2],
                "delay_m": self.delays[ok],
                "flip_ambiguous": self.flip_ambiguous[ok],
            }
        )

    def biases(self) -> RangeBiases:
        """The node delays as a bias table (one anchor row per determined node)."""
        from uwbswarm.io.biases import RangeBiases

        ok = self.determined
        nan = np.full(int(ok.sum()), np.nan)
        return RangeBiases(self.ids[ok].astype(np.float64), nan, nan, self.delays[ok], self.delay_sigma[ok])


class DelayModel(Choice):
    """Which delays are estimated: one per ``node``, one ``common`` to every node (half the bias every
    range shares), ``none``, or ``auto`` (the default): per node only when that fits the links
    significantly better than a common one (:func:`_choose_delays`)."""

    __label__ = "delay model"

    AUTO = "auto"
    NODE = "node"
    COMMON = "common"
    NONE = "none"


# --- the model -----------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _Layout:
    """Which parameters are free: coordinates ``index`` (N, D) (-1 where fixed by the gauge), delays."""

    index: IntArray
    delay_index: IntArray  # (N,), -1 without delays
    n_params: int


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


def network_fisher(
    positions: npt.ArrayLike,
    node_a: npt.ArrayLike,
    node_b: npt.ArrayLike,
    std_error: npt.ArrayLike,
    gauge: tuple[int, ...],
    *,
    delays: DelayModel | str = DelayModel.NODE,
) -> tuple[FloatArray, IntArray]:
    """Fisher information of a network calibration at known positions, in the ``nodes`` gauge.

    Parameters
    ----------
    positions : (N, D) float, m
        True positions, already in the gauge (node a at 0, b on +x, ...).
    node_a, node_b : (L,) int
    std_error : (L,) float, m
        Standard deviation of each link's mean.
    gauge : tuple of int
        (a, b[, c]) as :func:`calibrate_network` uses them.
    delays : DelayModel or str

    Returns
    -------
    fisher : (P, P) float64
        For the free coordinates then the delays.
    index : (N, D) int64
        Parameter index of each coordinate (-1 where the gauge fixes it).
    """
    x = np.asarray(positions, dtype=np.float64)
    n, dim = x.shape
    a = np.asarray(node_a, dtype=np.int64)
    b = np.asarray(node_b, dtype=np.int64)
    lay = _layout(n, dim, _gauge_fixed(n, dim, gauge), DelayModel.parse(delays), np.ones(n, bool))
    j = _jacobian(x, a, b, 1.0 / np.asarray(std_error, dtype=np.float64), lay).toarray()
    return j.T @ j, lay.index


# --- the gauge -----------------------------------------------------------------------------------------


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
    return np.asarray(out, dtype=np.float64)


# --- the start ----------------------------------------------------------------------------------------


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


def _relocate(
    x: FloatArray,
    d: FloatArray,
    a: IntArray,
    b: IntArray,
    m: FloatArray,
    w: FloatArray,
    movable: BoolArray,
    loss: str = "soft_l1",
) -> tuple[FloatArray, bool]:
    """Move nodes stuck in a local minimum (a fold, a flip, or a node bent towards its NLOS links): each
    movable node in turn is placed at the best candidate for its own links' cost under ``loss`` (soft-L1
    or the one-sided Cauchy, as the fit's), when that beats its place by more than FLIP_CHI2. The
    candidates are the points of a grid over the layout and the points where its links' circles (2-D:
    pairs of links) or spheres (3-D: triples) meet: a minimal set of links that are all good puts the node
    within their noise of its place, which a grid coarser than the Cauchy loss's width would miss (RANSAC
    on the node's links).
    Returns the layout and whether a node moved (a moved gauge node leaves the layout out of its gauge)."""
    dim = x.shape[1]
    lo, hi = x[movable | ~movable].min(axis=0), x.max(axis=0)
    pad = 0.25 * (hi - lo) + 1e-9
    axes = [np.linspace(lo[k] - pad[k], hi[k] + pad[k], RELOCATE_GRID) for k in range(dim)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, dim)
    moved = False
    out = x.copy()

    def cost(points: FloatArray, i: int, sel: BoolArray) -> FloatArray:
        other = np.where(a[sel] == i, b[sel], a[sel])
        r = (m[sel] - np.linalg.norm(points[:, None] - out[other][None], axis=-1) - d[i] - d[other]) * w[sel]
        if loss == ROBUST_LOSS:
            rho = _long_cauchy(r)[0] ** 2
        else:
            rho = 2.0 * (np.sqrt(1.0 + r**2) - 1.0)
        return np.asarray(np.sum(rho, axis=1), dtype=np.float64)

    for i in (int(v) for v in np.flatnonzero(movable)):
        sel = (a == i) | (b == i)
        if not sel.any():
            continue
        here = float(cost(out[i][None], i, sel)[0])
        other = np.where(a[sel] == i, b[sel], a[sel])
        points = np.concatenate([grid, _meets(out[other], m[sel] - d[i] - d[other])])
        c = cost(points, i, sel)
        best = int(np.argmin(c))
        if c[best] < here - FLIP_CHI2:
            out[i] = points[best]
            moved = True
    return out, moved


def reject_limits(n_links: int) -> tuple[float, float]:
    """(long, short): the studentised residuals beyond which one of ``n_links`` links is rejected, the
    one-sided normal points of REJECT_ALPHA_LONG / n_links and REJECT_ALPHA_SHORT / n_links (3.97 and 4.50
    for 28 links)."""
    from scipy.stats import norm

    k = max(int(n_links), 1)
    return float(norm.isf(REJECT_ALPHA_LONG / k)), float(norm.isf(REJECT_ALPHA_SHORT / k))


def _msac_rho(z: FloatArray, z_long: float) -> FloatArray:
    """One-sided MSAC cost of whitened residuals z (e = measured - modelled): z² up to z_long² for a
    link that reads long (an NLOS link costs the same however long it reads), up to SHORT_CAP² for one that
    reads short (no path is shorter than the direct one: a layout that needs links to read short is
    wrong, not a few NLOS links away from right)."""
    return np.asarray(np.minimum(z**2, np.where(z > 0, z_long**2, SHORT_CAP**2)), dtype=np.float64)


def _msac(
    x: FloatArray, d: FloatArray, a: IntArray, b: IntArray, m: FloatArray, w: FloatArray, z_long: float
) -> float:
    """MSAC cost of a layout over its links (:func:`_msac_rho`)."""
    return float(np.sum(_msac_rho(_residual(x, d, a, b, m) * w, z_long)))


def _consensus(
    x: FloatArray,
    d: FloatArray,
    lay: _Layout,
    a: IntArray,
    b: IntArray,
    m: FloatArray,
    w: FloatArray,
    active: BoolArray,
    g: tuple[int, ...],
    z_long: float,
) -> tuple[FloatArray, FloatArray, bool]:
    """One consensus step over every link: each active node in turn is tried at the CONSENSUS_TRIES places
    where pairs (2-D) or triples (3-D) of its links meet that fit most of its links (:func:`_meets`, MSAC
    cost), the whole layout refitted robustly from there; the best layout is kept when it lowers the
    network's MSAC cost by more than CONSENSUS_GAIN. A node bent towards its NLOS links holds its good
    links out and its neighbours follow it a little, so the place must be judged after the others have
    moved back.
    Returns the layout, the delays and whether it changed."""
    best_cost = _msac(x, d, a, b, m, w, z_long)
    best: tuple[FloatArray, FloatArray] | None = None
    for i in (int(v) for v in np.flatnonzero(active)):
        mine = (a == i) | (b == i)
        other = np.where(a[mine] == i, b[mine], a[mine])
        points = _meets(x[other], m[mine] - d[i] - d[other])
        if len(points) == 0:
            continue
        r = (m[mine] - np.linalg.norm(points[:, None] - x[other][None], axis=-1) - d[i] - d[other]) * w[mine]
        local = np.sum(_msac_rho(r, z_long), axis=1)
        for k in np.argsort(local)[:CONSENSUS_TRIES]:
            if np.linalg.norm(points[k] - x[i]) < 1e-6:
                continue
            trial = x.copy()
            trial[i] = points[k]
            trial = _to_gauge(trial, g)
            xt, dt = _fit(trial, d, lay, a, b, m, w, ROBUST_LOSS)
            cost = _msac(xt, dt, a, b, m, w, z_long)
            if cost < best_cost - CONSENSUS_GAIN:
                best_cost, best = cost, (xt, dt)
    if best is None:
        return x, d, False
    return best[0], best[1], True


def _meets(centres: FloatArray, radii: FloatArray) -> FloatArray:
    """Points where circles (2-D, every pair) or spheres (3-D, every triple) of the given centres (K, D)
    and radii (K,) meet: (C, D). Where two circles miss each other, the point of the first nearest the
    second; where three spheres miss, the foot of the line their planes share."""
    from itertools import combinations

    k, dim = centres.shape
    if k < dim:
        return np.zeros((0, dim))
    idx = np.array(list(combinations(range(k), dim)), dtype=np.int64)
    c, r = centres[idx], np.abs(radii[idx])
    if dim == 2:
        u = c[:, 1] - c[:, 0]
        dist = np.maximum(np.linalg.norm(u, axis=1), 1e-12)
        u = u / dist[:, None]
        along = (r[:, 0] ** 2 - r[:, 1] ** 2 + dist**2) / (2.0 * dist)
        across = np.sqrt(np.clip(r[:, 0] ** 2 - along**2, 0.0, None))
        normal = np.stack([-u[:, 1], u[:, 0]], axis=1)
        foot = c[:, 0] + along[:, None] * u
        return np.concatenate([foot + across[:, None] * normal, foot - across[:, None] * normal])
    # 3-D: |p - c_j|² = r_j² minus the first gives two planes n_j . p = q_j; their line p0 + t v meets
    # the first sphere where |p0 + t v - c_0|² = r_0².
    n1, n2 = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]
    q1 = 0.5 * (r[:, 0] ** 2 - r[:, 1] ** 2 + np.sum(n1**2, axis=1))
    q2 = 0.5 * (r[:, 0] ** 2 - r[:, 2] ** 2 + np.sum(n2**2, axis=1))
    v = np.cross(n1, n2)
    vv = np.maximum(np.sum(v**2, axis=1), 1e-12)
    # The point of the line nearest c_0 (relative to c_0): (q1 (n2 x v) + q2 (v x n1)) / |v|².
    p0 = (q1[:, None] * np.cross(n2, v) + q2[:, None] * np.cross(v, n1)) / vv[:, None]
    t = np.sqrt(np.clip((r[:, 0] ** 2 - np.sum(p0**2, axis=1)) / vv, 0.0, None))
    return np.concatenate([c[:, 0] + p0 + t[:, None] * v, c[:, 0] + p0 - t[:, None] * v])


# --- the solve ----------------------------------------------------------------------------------------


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


def _flip_ambiguous(x: FloatArray, a: IntArray, b: IntArray, sd: FloatArray, active: BoolArray) -> BoolArray:
    """Nodes whose mirror across the best line (2-D) or plane (3-D) of their neighbours fits within
    FLIP_CHI2 of the links' chi-square."""
    n, dim = x.shape
    out = np.zeros(n, bool)
    for i in np.flatnonzero(active):
        mine = (a == i) | (b == i)
        nb = np.where(a[mine] == i, b[mine], a[mine])
        if len(nb) == 0:
            continue
        q = x[nb]
        c = q.mean(axis=0)
        _, _, vt = np.linalg.svd(q - c, full_matrices=True)
        normal = vt[dim - 1] if len(nb) >= dim else vt[-1]
        h = float((x[i] - c) @ normal)
        mirror = x[i] - 2.0 * h * normal
        change = np.linalg.norm(mirror - q, axis=1) - np.linalg.norm(x[i] - q, axis=1)
        out[i] = float(np.sum((change / sd[mine]) ** 2)) < FLIP_CHI2
    return out


def calibrate_network(
    node_a: npt.ArrayLike,
    node_b: npt.ArrayLike,
    range_m: npt.ArrayLike,
    n_nodes: int,
    *,
    dim: int | None = None,
    gauge: tuple[int, ...] | None = None,
    surveyed: npt.ArrayLike | None = None,
    delays: DelayModel | str = DelayModel.AUTO,
    ids: npt.ArrayLike | None = None,
    t: npt.ArrayLike | None = None,
    motion: bool = True,
) -> NetworkCalibration:
    """Node positions, delays and covariances from inter-node ranges (see the module docstring).

    Parameters
    ----------
    node_a, node_b : (R,) int
        Node indices of each range, 0 .. n_nodes - 1.
    range_m : (R,) float, m
    n_nodes : int
    dim : {2, 3} or None
        None: chosen from the MDS eigenvalues.
    gauge : tuple of int, optional
        (a, b, c) node indices of the ``nodes`` gauge; default the first nodes that make a good triangle.
    surveyed : (N, 3) float, m, optional
        Surveyed positions, NaN rows for nodes without: the result is moved onto them (at least 2 nodes in
        2-D, 3 in 3-D).
    delays : DelayModel or str
        ``auto`` (default), ``node``, ``common`` or ``none`` (ranges taken as unbiased); see DelayModel.
    ids : (N,) int, optional
        Node ids, for the result and its notes (default the indices).
    t : (R,) float, s, optional
        Time of each range: with ``motion``, nodes that move are found and only the ranges from before
        their motion are used (:func:`uwbswarm.calibration.static_parts`). Without times every range is
        taken as measured in one layout.
    motion : bool
        Look for moving nodes (needs ``t``).

    Returns
    -------
    NetworkCalibration
    """
    if dim not in (None, 2, 3):
        raise ConfigError(f"--dim must be 2 or 3; got {dim}")
    delays = DelayModel.parse(delays)
    names = np.arange(n_nodes, dtype=np.int64) if ids is None else np.asarray(ids, dtype=np.int64)
    if names.shape != (n_nodes,):
        raise ConfigError(f"{names.shape[0]} ids for {n_nodes} nodes")

    def listed(sel: BoolArray) -> str:
        return ", ".join(str(int(v)) for v in names[sel])

    notes: list[str] = []
    na = np.asarray(node_a, dtype=np.int64)
    nb = np.asarray(node_b, dtype=np.int64)
    rm = np.asarray(range_m, dtype=np.float64)
    good = usable(rm) if na.shape == rm.shape else np.ones(rm.shape, bool)
    left_out = int((~good).sum())
    if left_out:
        notes.append(
            f"{left_out} of {len(rm)} ranges left out: {int((~np.isfinite(rm)).sum())} not finite, "
            f"{int((rm <= 0).sum())} zero or negative, {int((rm >= MAX_RANGE_M).sum())} beyond "
            f"{MAX_RANGE_M:.0f} m (the rated range)"
        )
    moving = np.zeros(n_nodes, bool)
    moved_at = np.full(n_nodes, np.nan)
    cut: FloatArray | None = None
    if t is not None and motion:
        from uwbswarm.calibration.motion import static_parts

        parts = static_parts(t, na, nb, rm, n_nodes)
        moving, moved_at = parts.moving, parts.moved_at
        na, nb, rm = na[parts.keep], nb[parts.keep], rm[parts.keep]
        cut = parts.link_cut
        if moving.any():
            t0 = float(np.min(np.asarray(t, dtype=np.float64)))
            when = ", ".join(f"{names[i]} at {moved_at[i] - t0:.1f} s" for i in np.flatnonzero(moving))
            notes.append(
                f"nodes {listed(moving)} move (most of their links leave their starting level; {when} "
                f"from the start): only the {int(np.isfinite(cut).sum())} links' ranges from before the "
                f"motion are used ({int((~parts.keep).sum())} of {len(parts.keep)} ranges left out), and "
                "the layout is the one at the start"
            )
        elif parts.link_deviates.any():
            pairs = ", ".join(
                f"{names[i]}-{names[j]}"
                for i, j in zip(
                    parts.link_a[parts.link_deviates], parts.link_b[parts.link_deviates], strict=True
                )
            )
            notes.append(
                f"no node moves; links {pairs} change level in time without a node moving (multipath): "
                "used whole"
            )
    links = link_means(na, nb, rm, n_nodes)
    if cut is None or len(cut) != len(links.a):
        cut = np.full(len(links.a), np.inf)
    active = np.zeros(n_nodes, bool)
    active[links.a] = True
    active[links.b] = True
    if active.sum() < 3:
        raise GeometryError(
            f"inter-node ranges link only {int(active.sum())} nodes; a layout needs 3 or more"
            + (
                f" ({left_out} ranges not usable: not finite, not positive or beyond {MAX_RANGE_M:.0f} m)"
                if left_out
                else ""
            )
        )
    linked = active.copy()
    if gauge is not None:
        bad = [g for g in gauge if not (0 <= g < n_nodes and active[g])]
        if len(set(gauge)) != len(gauge) or len(gauge) != 3 or bad:
            raise ConfigError(f"the gauge needs 3 distinct linked nodes; got {gauge}")
    first = DelayModel.COMMON if delays is DelayModel.AUTO else delays
    if dim is None:
        dim, trial = _choose_dim(links, n_nodes, active, gauge, first, notes)
    else:
        trial = _solve(links, n_nodes, dim, active, gauge, first)
    if delays is DelayModel.AUTO:
        delays, trial = _choose_delays(links, n_nodes, dim, active, gauge, trial, notes)
    active, x, dvec, cov, dsig, g, tau, rejected, used, _ = trial
    if (~active & linked).any():
        deg = np.bincount(links.a, minlength=n_nodes) + np.bincount(links.b, minlength=n_nodes)
        need = dim + (1 if delays is DelayModel.NODE else 0)
        counts = ", ".join(f"{names[i]} has {deg[i]}" for i in np.flatnonzero(~active & linked))
        notes.append(
            f"nodes {listed(~active & linked)} are not determined by the links and are left out: a "
            f"{dim}-D place{' and a delay' if need > dim else ''} need {need} links to determined nodes, "
            f"not on one line{' or plane' if dim == 3 else ''} ({counts} links in all)"
        )
    a, b = links.a, links.b
    sd = np.sqrt(links.std_error**2 + tau**2)
    resid = np.full(len(a), np.nan)
    resid[used] = _residual(x, dvec, a[used], b[used], links.mean[used])
    kept = used & ~rejected
    flips = _flip_ambiguous(x, a[kept], b[kept], sd[kept], active)
    if flips.any():
        notes.append(
            f"nodes {listed(flips)} are flip-ambiguous: their mirror image "
            "across their neighbours fits the ranges as well"
        )
    if rejected.any():
        z_long, z_short = reject_limits(int(used.sum()))
        pairs = ", ".join(f"{names[i]}-{names[j]}" for i, j in zip(a[rejected], b[rejected], strict=True))
        notes.append(
            f"links rejected as outliers (studentised residual above {z_long:.2f} long or {z_short:.2f} "
            f"short: a good link of these {int(used.sum())} is lost once in "
            f"{1 / REJECT_ALPHA_LONG:.0f} calibrations): {pairs}"
        )
    pos = np.full((n_nodes, 3), np.nan)
    pos[active, :dim] = x[active]
    if dim == 2:
        pos[active, 2] = 0.0
    cov3 = np.full((n_nodes, 3, 3), np.nan)
    cov3[active] = 0.0
    cov3[np.ix_(active, np.arange(dim), np.arange(dim))] = cov[active]
    if dim == 2:
        cov3[active, 2, 2] = np.nan  # a 2-D layout says nothing about heights: z = 0 is the model's
    gn = [int(names[i]) for i in g]
    notes.append(
        f"ranges fix the layout up to a rigid motion and a reflection: gauge node {gn[0]} at the origin, "
        f"node {gn[1]} on +x, node {gn[2]} in the xy-plane at y > 0"
        + (f", node {gn[3]} at z > 0" if dim == 3 else "")
        + " (the mirror image fits the ranges as well)"
    )
    aligned, reflected, align_rms = False, False, float("nan")
    if surveyed is not None:
        pos, cov3, reflected, align_rms = _align(
            pos, cov3, np.asarray(surveyed, dtype=np.float64), dim, active
        )
        aligned = True
        notes.append(
            f"aligned to the surveyed points (RMS {align_rms:.3f} m"
            + (", with a reflection: the survey resolves the mirror)" if reflected else ")")
        )
    dout = np.where(active, dvec, np.nan)
    dsig_out = np.where(active, dsig, np.nan)
    rms = float(np.sqrt(np.mean(resid[kept] ** 2))) if kept.any() else float("nan")
    return NetworkCalibration(
        names,
        pos,
        cov3,
        dout,
        dsig_out,
        dim,
        g,
        aligned,
        reflected,
        active.copy(),
        flips,
        a,
        b,
        links.mean,
        resid,
        links.std_error,
        rejected,
        tau,
        rms,
        align_rms,
        notes,
        moving,
        moved_at,
        cut,
        left_out,
    )


_Trial = tuple[
    BoolArray,
    FloatArray,
    FloatArray,
    FloatArray,
    FloatArray,
    tuple[int, ...],
    float,
    BoolArray,
    BoolArray,
    float,
]


def _solve(
    links: LinkMeans,
    n: int,
    dim: int,
    active_in: BoolArray,
    gauge: tuple[int, ...] | None,
    delays: DelayModel,
) -> _Trial:
    """The solve in ``dim`` dimensions, leaving out nodes the links do not determine: (active, x, delays,
    cov, delay sigma, gauge, tau, rejected, used, chi-square of the kept links at tau)."""
    active = active_in.copy()
    need = dim + (1 if delays is DelayModel.NODE else 0)
    for _attempt in range(n + 1):
        # A node with fewer links than unknowns cannot be placed; leaving it out can starve others.
        while True:
            keep = active[links.a] & active[links.b]
            deg = np.bincount(links.a[keep], minlength=n) + np.bincount(links.b[keep], minlength=n)
            short = active & (deg < need)
            if not short.any():
                break
            active &= ~short
        if active.sum() < dim + 1:
            raise GeometryError(
                f"only {int(active.sum())} nodes have {need} links or more; a {dim}-D layout needs {dim + 1}"
            )
        rejected = np.zeros(len(links.a), bool)
        null, x, d, cov, dsig, g, tau, rejected, used = _solve_active(
            links, n, dim, active, gauge, delays, rejected
        )
        if null is None:
            kept = used & ~rejected
            sd = np.sqrt(links.std_error[kept] ** 2 + tau**2)
            e = _residual(x, d, links.a[kept], links.b[kept], links.mean[kept])
            return active, x, d, cov, dsig, g, tau, rejected, used, float(np.sum((e / sd) ** 2))
        if gauge is not None and null[list(gauge)].any():
            raise GeometryError(f"gauge nodes {gauge} are not determined by the links; choose others")
        active &= ~null
    raise GeometryError("the links determine no layout")


def _choose_dim(
    links: LinkMeans,
    n: int,
    active: BoolArray,
    gauge: tuple[int, ...] | None,
    delays: DelayModel,
    notes: list[str],
) -> tuple[int, _Trial]:
    """2-D unless the 3-D fit keeps every node and lowers the chi-square (at the 3-D fit's tau) by more
    than the 0.1 % point of chi-square with one degree per extra coordinate: delays bend the ranges off
    any plane, so the MDS eigenvalues alone would call a flat network 3-D."""
    from scipy.stats import chi2

    two = _solve(links, n, 2, active, gauge, delays)
    if active.sum() < 5:
        notes.append("dimension 2: fewer than 4 nodes")
        return 2, two
    try:
        three = _solve(links, n, 3, active, gauge, delays)
    except GeometryError:
        notes.append("dimension 2: the links do not determine a 3-D layout (--dim 3 to insist)")
        return 2, two
    if not np.array_equal(three[0], two[0]):
        notes.append("dimension 2: a 3-D layout leaves nodes undetermined (flat network; --dim 3 to insist)")
        return 2, two
    kept = two[8] & ~two[7]
    sd3 = np.sqrt(links.std_error[kept] ** 2 + three[6] ** 2)
    e2 = _residual(two[1], two[2], links.a[kept], links.b[kept], links.mean[kept])
    chi_two = float(np.sum((e2 / sd3) ** 2))
    extra = int(three[0].sum()) - 3
    limit = float(chi2.ppf(0.999, max(extra, 1)))
    dim = 3 if chi_two - three[9] > limit else 2
    notes.append(
        f"dimension {dim}: 3-D lowers the links' chi-square by {chi_two - three[9]:.1f} "
        f"({'more' if dim == 3 else 'less'} than the 0.1 % point {limit:.1f} for {extra} more coordinates); "
        "--dim overrides"
    )
    return dim, (three if dim == 3 else two)


def _choose_delays(
    links: LinkMeans,
    n: int,
    dim: int,
    active: BoolArray,
    gauge: tuple[int, ...] | None,
    common: _Trial,
    notes: list[str],
) -> tuple[DelayModel, _Trial]:
    """One delay per node only when it keeps every node and predicts each link from the others better
    than one common delay does (the leave-one-out residual e / (1 - h) of each link, h its leverage: the
    PRESS statistic). Per-node delays trade off against the positions (a node's delay and its distance to
    the others move its ranges alike); a chi-square test would take them whenever they lower the residuals,
    even when they only follow scatter peculiar to single links, which prediction does not reward."""
    try:
        node = _solve(links, n, dim, active, gauge, DelayModel.NODE)
    except GeometryError:
        notes.append("delays: one common delay (the links do not determine one per node)")
        return DelayModel.COMMON, common
    if not np.array_equal(node[0], common[0]):
        notes.append("delays: one common delay (one per node leaves nodes undetermined)")
        return DelayModel.COMMON, common
    kept = node[8] & ~node[7] & ~common[7]
    a, b, m = links.a[kept], links.b[kept], links.mean[kept]
    press = {}
    for name, model, trial in (("node", DelayModel.NODE, node), ("common", DelayModel.COMMON, common)):
        lay = _layout(n, dim, _gauge_fixed(n, dim, trial[5]), model, trial[0])
        w = 1.0 / np.sqrt(links.std_error[kept] ** 2 + trial[6] ** 2)
        jac = _jacobian(trial[1], a, b, w, lay).toarray()
        h = np.einsum("ij,jk,ik->i", jac, np.linalg.pinv(jac.T @ jac), jac)
        e = _residual(trial[1], trial[2], a, b, m)
        press[name] = float(np.sqrt(np.mean((e / np.clip(1.0 - h, 1e-6, None)) ** 2)))
    better = press["node"] < press["common"]
    notes.append(
        f"delays: {'one per node' if better else 'one common delay'}: it predicts each link from the others "
        f"better (leave-one-out RMS {press['node']:.3f} m per node against {press['common']:.3f} m common; "
        "--delays overrides)"
    )
    return (DelayModel.NODE, node) if better else (DelayModel.COMMON, common)


def _solve_active(
    links: LinkMeans,
    n: int,
    dim: int,
    active: BoolArray,
    asked: tuple[int, ...] | None,
    delays: DelayModel,
    rejected_in: BoolArray,
) -> tuple[
    BoolArray | None,
    FloatArray,
    FloatArray,
    FloatArray,
    FloatArray,
    tuple[int, ...],
    float,
    BoolArray,
    BoolArray,
]:
    """One solve on the active nodes: (null-space nodes or None, x, delays, cov (N, D, D), delay sigma,
    gauge, tau, rejected links, links used)."""
    used = active[links.a] & active[links.b]
    start = _mds(n, links, active, dim)
    g = _choose_gauge(start, active, asked)
    base = _to_gauge(start, g)
    lay = _layout(n, dim, _gauge_fixed(n, dim, g), delays, active)
    a_all, b_all, m_all, s_all = links.a, links.b, links.mean, links.std_error
    rejected = rejected_in & used
    red_share = max(1.0 - lay.n_params / max(int(used.sum()), 1), 1e-3)
    d0 = np.zeros(n)
    x = base
    sel = used & ~rejected
    if delays is DelayModel.NODE:
        # Per-node delays trade off against the positions, and a robust fit from the MDS start has many
        # valleys: the layout is first found with one common delay (that fit's scatter takes the delays'
        # spread), and the per-node fit starts from it.
        lay_c = _layout(n, dim, _gauge_fixed(n, dim, g), DelayModel.COMMON, active)
        x, d0, tau_c = _robust(x, d0, lay_c, links, sel, red_share, active, g)
        x, d0, tau = _robust(x, d0, lay, links, sel, red_share, active, g, warm=tau_c)
    else:
        x, d0, tau = _robust(x, d0, lay, links, sel, red_share, active, g)
    given = rejected.copy()
    limits = reject_limits(int(used.sum()))
    for _round in range(n + 1):
        rejected = given | _first_suspects(x, d0, links, used & ~given, tau, limits)
        x, d0, tau, rejected, cov, null = _snoop(x, d0, lay, links, used, rejected, tau, red_share, n, limits)
        if null is not None:
            return null, x, d0, np.zeros(0), np.zeros(0), g, tau, rejected, used
        # Consensus over all the links, the rejected ones too: a node bent towards its NLOS links can hold
        # its good links out as outliers. A node that a minimal set of its links puts where more of them
        # fit (MSAC: each link costs its chi-square up to the rejection point) moves there, and the
        # rejections are decided again.
        sel = used & ~given
        w = 1.0 / np.sqrt(s_all[sel] ** 2 + tau**2)
        if not (rejected & ~given).any():
            break
        x_new, d_new, moved = _consensus(
            x, d0, lay, a_all[sel], b_all[sel], m_all[sel], w, active, g, limits[0]
        )
        if not moved:
            break
        x, d0 = x_new, d_new
    cov_n = np.zeros((n, dim, dim))
    for i in np.flatnonzero(active):
        idx = lay.index[i]
        ok = idx >= 0
        sub = np.zeros((dim, dim))
        sub[np.ix_(ok, ok)] = cov[np.ix_(idx[ok], idx[ok])]
        cov_n[i] = sub
    dsig = np.zeros(n)
    has = lay.delay_index >= 0
    dsig[has] = np.sqrt(np.diag(cov)[lay.delay_index[has]])
    return None, x, d0, cov_n, dsig, g, tau, rejected, used


def _robust(
    x: FloatArray,
    d0: FloatArray,
    lay: _Layout,
    links: LinkMeans,
    sel: BoolArray,
    red_share: float,
    active: BoolArray,
    g: tuple[int, ...],
    warm: float | None = None,
) -> tuple[FloatArray, FloatArray, float]:
    """Plain least squares from the start (its basin is the widest), then robust at the prior tau, then the
    one-sided Cauchy passes, each at the tau the last one's residuals give (graduated non-convexity); from
    a robust start (``warm``, its tau), only the Cauchy passes. Returns x, delays, tau."""
    a, b, m, s = links.a[sel], links.b[sel], links.mean[sel], links.std_error[sel]
    tau = DEFAULT_SIGMA_M if warm is None else warm
    n = len(x)
    first = () if warm is not None else ("linear", "soft_l1")
    for loss in (*first, *([ROBUST_LOSS] * ROBUST_PASSES)):
        w = 1.0 / np.sqrt(s**2 + tau**2)
        x, d0 = _fit(x, d0, lay, a, b, m, w, loss)
        # Every node may move, the gauge nodes too (then the layout is moved back into the gauge): three
        # NLOS links at the origin node bend the whole layout unless that node can go where its other
        # links put it.
        for _pass in range(n):
            x_new, moved = _relocate(x, d0, a, b, m, w, active, loss)
            if not moved:
                break
            x, d0 = _fit(_to_gauge(x_new, g), d0, lay, a, b, m, w, loss)
        fresh = _tau(_residual(x, d0, a, b, m), s, red_share)
        # Each pass weighs the far links less, so the fit bends less and tau shrinks; stop when it settles.
        # Tau falls by at most half a pass (graduated non-convexity: a fit bent by NLOS links is only
        # trusted to tell the good links from the bad ones at a scale a little under its own).
        settled = loss == ROBUST_LOSS and abs(fresh - tau) <= 0.05 * max(tau, 1e-4)
        tau = max(fresh, 0.5 * tau) if loss == ROBUST_LOSS else fresh
        if settled:
            break
    return x, d0, tau


def _first_suspects(
    x: FloatArray,
    d: FloatArray,
    links: LinkMeans,
    sel: BoolArray,
    tau: float,
    limits: tuple[float, float],
) -> BoolArray:
    """Links the robust fit leaves far out (L,): a whitened residual beyond the limits (long, short;
    :func:`reject_limits`), largest first and at most MAX_REJECT_SHARE of the links. The robust fit has
    hardly been bent by them, so this catches several NLOS links at once, which one-at-a-time data snooping
    on a least-squares fit (that all of them bend) would mask; :func:`_snoop` then tests each again, and
    takes back those the clean fit predicts."""
    idx = np.flatnonzero(sel)
    e = _residual(x, d, links.a[idx], links.b[idx], links.mean[idx])
    z = e / np.sqrt(links.std_error[idx] ** 2 + tau**2)
    out = np.zeros(len(links.a), bool)
    bad = np.flatnonzero((z > limits[0]) | (z < -limits[1]))
    bad = bad[np.argsort(-np.abs(z[bad]))][: int(MAX_REJECT_SHARE * sel.sum())]
    out[idx[bad]] = True
    return out


def _snoop(
    x: FloatArray,
    d0: FloatArray,
    lay: _Layout,
    links: LinkMeans,
    used: BoolArray,
    rejected_in: BoolArray,
    tau: float,
    red_share: float,
    n: int,
    limits: tuple[float, float],
) -> tuple[FloatArray, FloatArray, float, BoolArray, FloatArray, BoolArray | None]:
    """Least squares on the kept links, and one link at a time: the worst kept link is rejected while its
    studentised residual e / (sd sqrt(1 - h)) fails the one-sided tests (h its leverage); otherwise the
    rejected link the kept ones predict best is taken back when its prediction residual
    e / (sd sqrt(1 + h*)) (h* = j C j^T, the variance of the prediction) passes them. A link without
    redundancy (h = 1: a node held by no more links than unknowns) cannot be tested and is kept. Returns x,
    delays, tau, rejected, the covariance of the parameters, and the null-space nodes
    (None when the fit determines every active node)."""
    a_all, b_all, m_all, s_all = links.a, links.b, links.mean, links.std_error
    rejected = rejected_in.copy()
    need = lay.index.shape[1] + (1 if len(np.unique(lay.delay_index[lay.delay_index >= 0])) > 1 else 0)
    max_reject = int(MAX_REJECT_SHARE * used.sum())
    seen: set[bytes] = set()
    updates = 0
    cov = np.zeros((0, 0))
    for _step in range(4 * len(used) + 8):
        sel = used & ~rejected
        w = 1.0 / np.sqrt(s_all[sel] ** 2 + tau**2)
        x, d0 = _fit(x, d0, lay, a_all[sel], b_all[sel], m_all[sel], w, FINAL_LOSS)
        # The scatter of the links kept, once the rejected ones no longer bend the fit (a few updates:
        # tau and the fit settle together, or tau is left where it stands). From their chi-square, not
        # their median: the robust fit's median scatter is that of the links it chose to fit, and real
        # links scatter with heavier tails than a Gaussian (antenna patterns, body offsets); judged by the
        # median, their tails would read as NLOS. A link that is NLOS stands out either way (decimetres
        # against centimetres), and the robust fit has already held the worst out.
        red = max(1.0 - lay.n_params / max(int(sel.sum()), 1), 1e-3)
        e_kept = _residual(x, d0, a_all[sel], b_all[sel], m_all[sel])
        fresh = _tau(e_kept, s_all[sel], red, robust=False)
        if abs(fresh - tau) > 0.05 * max(tau, 1e-4) and updates < TAU_UPDATES:
            tau = fresh
            updates += 1
            continue
        updates = 0
        j = _jacobian(x, a_all[sel], b_all[sel], w, lay).toarray()
        null = _null_nodes(j, lay)
        null |= (lay.delay_index >= 0) & (np.abs(d0) > 0.99 * MAX_DELAY_M)
        if null.any():
            return x, d0, tau, rejected, cov, null
        cov = np.linalg.inv(j.T @ j)
        state = rejected.tobytes()
        if state in seen:
            break
        seen.add(state)
        # Kept links: studentised residuals; a link with no redundancy tests nothing.
        kept_idx = np.flatnonzero(sel)
        e = _residual(x, d0, a_all[sel], b_all[sel], m_all[sel]) * w
        h = np.einsum("ij,jk,ik->i", j, cov, j)
        free = 1.0 - h > 1e-6
        z = np.where(free, e / np.sqrt(np.clip(1.0 - h, 1e-12, None)), 0.0)
        # A rejection may not starve a node of the links that determine it.
        deg = np.bincount(a_all[sel], minlength=n) + np.bincount(b_all[sel], minlength=n)
        spare = (deg[a_all[sel]] > need) & (deg[b_all[sel]] > need)
        fails = ((z > limits[0]) | (z < -limits[1])) & spare
        if fails.any() and int(rejected.sum()) < max_reject:
            worst = int(np.argmax(np.where(fails, np.abs(z), -np.inf)))
            rejected[kept_idx[worst]] = True
            continue
        # Rejected links: prediction residuals from the kept ones.
        out_idx = np.flatnonzero(used & rejected)
        if len(out_idx) == 0:
            break
        wo = 1.0 / np.sqrt(s_all[out_idx] ** 2 + tau**2)
        jo = _jacobian(x, a_all[out_idx], b_all[out_idx], wo, lay).toarray()
        eo = _residual(x, d0, a_all[out_idx], b_all[out_idx], m_all[out_idx]) * wo
        zo = eo / np.sqrt(1.0 + np.einsum("ij,jk,ik->i", jo, cov, jo))
        fits = (zo <= limits[0]) & (zo >= -limits[1])
        if not fits.any():
            break
        rejected[out_idx[int(np.argmin(np.where(fits, np.abs(zo), np.inf)))]] = False
    else:
        raise GeometryError("the link tests did not settle on a set of links to keep")  # pragma: no cover
    return x, d0, tau, rejected, cov, None


def _align(
    pos: FloatArray, cov: FloatArray, surveyed: FloatArray, dim: int, active: BoolArray
) -> tuple[FloatArray, FloatArray, bool, float]:
    """Rigid motion (reflection allowed) of the layout onto the surveyed points (Kabsch on the active
    nodes with a survey): positions, rotated covariances, whether reflected, RMS residual."""
    if surveyed.shape != pos.shape:
        raise ConfigError(f"surveyed positions have shape {surveyed.shape}; expected {pos.shape}")
    have = active & np.isfinite(surveyed).all(axis=1)
    if have.sum() < dim:
        raise ConfigError(
            f"aligning a {dim}-D layout needs {dim} surveyed nodes or more; {int(have.sum())} given"
        )
    p, q = pos[have, :dim], surveyed[have, :dim]
    pc, qc = p.mean(axis=0), q.mean(axis=0)
    u, _, vt = np.linalg.svd((p - pc).T @ (q - qc))
    rot = (u @ vt).T  # may be a reflection: ranges cannot tell, the survey can
    reflected = bool(np.linalg.det(rot) < 0)
    out = pos.copy()
    out[:, :dim] = (pos[:, :dim] - pc) @ rot.T + qc
    if dim == 2:
        out[active, 2] = float(np.mean(surveyed[have, 2]))
    cov_out = cov.copy()
    cov_out[:, :dim, :dim] = np.einsum("ij,njk,lk->nil", rot, cov[:, :dim, :dim], rot)
    if dim == 3:
        cov_out[:, :, :] = np.einsum("ij,njk,lk->nil", rot, cov, rot)
    rms = float(np.sqrt(np.mean(np.sum((out[have, :dim] - q) ** 2, axis=1))))
    return out, cov_out, reflected, rms


def calibrate_anchors(
    inter: InterRangeTable,
    *,
    dim: int | None = None,
    gauge: tuple[int, int, int] | None = None,
    surveyed: Anchors | None = None,
    delays: DelayModel | str = DelayModel.AUTO,
    source: str = "inter-node ranges",
    motion: bool = True,
) -> NetworkCalibration:
    """:func:`calibrate_network` on an inter-node range table, by node id.

    Parameters
    ----------
    inter : InterRangeTable
        Columns t|epoch, node_a, node_b, range_m (every channel pooled).
    dim : {2, 3} or None
    gauge : (3,) node ids, optional
        Node at the origin, node on +x, node in the xy-plane.
    surveyed : Anchors, optional
        Surveyed positions of some nodes (by id): the result is moved onto them.
    delays : DelayModel or str
    source : str
        Name of the table in error messages.
    motion : bool
        Find nodes that move and use only their ranges from before (needs a ``t`` column, s).

    Returns
    -------
    NetworkCalibration
        With ``ids`` the node ids.
    """
    import dataclasses

    f = inter.frame
    ids = np.unique(np.concatenate([f["node_a"].to_numpy(np.int64), f["node_b"].to_numpy(np.int64)]))
    if len(ids) < 3:
        raise GeometryError(f"{source}: ranges between {len(ids)} nodes; a layout needs 3 or more")
    a = np.searchsorted(ids, f["node_a"].to_numpy(np.int64))
    b = np.searchsorted(ids, f["node_b"].to_numpy(np.int64))
    g = None
    if gauge is not None:
        missing = [i for i in gauge if i not in ids]
        if missing:
            raise ConfigError(f"--gauge nodes {missing} have no range in {source} (nodes {ids.tolist()})")
        g = tuple(int(np.searchsorted(ids, i)) for i in gauge)
    surv = None
    if surveyed is not None:
        surv = np.full((len(ids), 3), np.nan)
        known = np.isin(surveyed.ids, ids)
        surv[np.searchsorted(ids, surveyed.ids[known])] = surveyed.positions[known]
    times = f["t"].to_numpy(np.float64) if "t" in f.columns else None
    if times is None and motion:
        log.info("%s: no t column; every range is taken as measured in one layout", source)
    try:
        out = calibrate_network(
            a,
            b,
            f["range_m"].to_numpy(np.float64),
            len(ids),
            dim=dim,
            gauge=g,
            surveyed=surv,
            delays=delays,
            ids=ids,
            t=times,
            motion=motion,
        )
    except (GeometryError, ConfigError) as err:
        # One line that names the input: what was wrong with the ranges of which file.
        raise type(err)(f"{source}: {err}") from err
    return dataclasses.replace(out, gauge=tuple(int(ids[i]) for i in out.gauge))
