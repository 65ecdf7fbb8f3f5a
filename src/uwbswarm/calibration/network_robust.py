"""The robust solve of a network calibration: NLOS links found and left out, stuck nodes moved.

NLOS and multipath only ever lengthen a range, so every test here is one-sided. On the model of
:mod:`uwbswarm.calibration.network_model`, one solve on the active nodes (:func:`_solve_active`) runs:

1. a robust trust-region least-squares fit (:func:`_robust`): plain, then soft-L1 at the default range
   sigma, then passes of a one-sided Cauchy loss (quadratic where a link reads short, log(1 + z²) where it
   reads long) with tau from the residuals (MAD, with the redundancy) but never below half the last pass's
   (graduated non-convexity), until tau settles. Each pass tries every node at the best place of a grid
   and of the points where pairs (triples in 3-D) of its links meet (:func:`_relocate`, :func:`_meets`).
   With per-node delays the layout is first found with one common delay;
2. the set of up to three links whose removal best explains the robust fit (:func:`_deletion_suspects`,
   all sets scored together on the linearised model: one at a time, NLOS links mask one another), or else
   the links the robust fit leaves beyond the rejection limits, are the first suspects
   (:func:`_first_suspects`); then data snooping on plain least squares of the kept links
   (:func:`_snoop`): the worst studentised residual beyond the limits is rejected, or else the rejected
   link the kept ones predict within them is taken back, one link at a time. The limits are one-sided
   Bonferroni points (:func:`reject_limits`: a good link of a network is lost once in
   1 / REJECT_ALPHA_LONG calibrations; a short link needs ten times more), and tau is the kept links'
   chi-square scatter;
3. a consensus step over every link (:func:`_consensus`, a one-sided MSAC cost) moves a node that a
   minimal set of its links puts where more links fit, and step 2 runs again. The final fit is plain least
   squares on the kept links, so it keeps the full efficiency on clean data;
4. where the links kept scatter beyond their own errors, other sets of links to reject
   (:func:`uwbswarm.calibration.network_subsets._clean_explanation`) are each solved afresh, and the one
   with the lower deletion score wins: delays per node can absorb NLOS links into a bent layout that no
   link test at its own scatter catches.
"""

from __future__ import annotations

import numpy as np
from scipy.special import chdtri

from uwbswarm.arrays import BoolArray, FloatArray, IntArray
from uwbswarm.calibration.links import LinkMeans
from uwbswarm.calibration.network_model import (
    FINAL_LOSS,
    MAX_DELAY_M,
    ROBUST_LOSS,
    DelayModel,
    _chi2,
    _choose_gauge,
    _fit,
    _gauge_fixed,
    _jacobian,
    _Layout,
    _layout,
    _link_sd,
    _links_needed,
    _long_cauchy_cost,
    _mds,
    _null_nodes,
    _residual,
    _tau,
    _to_gauge,
)
from uwbswarm.calibration.network_subsets import (
    DELETION_K,
    REJECT_ALPHA_LONG,
    REJECT_ALPHA_SHORT,
    _clean_explanation,
    _deletion_score,
    _deletion_suspects,
)
from uwbswarm.errors import GeometryError
from uwbswarm.estimate import DEFAULT_SIGMA_M

__all__ = [
    "CONSENSUS_GAIN",
    "CONSENSUS_TRIES",
    "FLIP_CHI2",
    "MAX_REJECT_SHARE",
    "REJECT_Z",
    "RELOCATE_GRID",
    "ROBUST_PASSES",
    "SHORT_CAP",
    "TAU_UPDATES",
    "reject_limits",
]

#: Two-sided 0.1 % point of the normal (the level of the flip test below).
REJECT_Z = 3.29
#: A node's mirror image across its neighbours' line or plane counts as fitting when it raises the link
#: chi-square by less than this (the 0.1 % level, one degree of freedom: 3.29²).
FLIP_CHI2 = REJECT_Z**2
#: Grid points per axis of the relocation search (a 40 x 40 grid puts a point within 1.8 % of the layout's
#: extent of any place: inside the basin of the true place for the least-squares fit that follows).
RELOCATE_GRID = 40
#: In 3-D the 40³ grid cost 30 of the 41 s of a TIERS case-4 calibration: there a grid of this many points
#: per axis is searched first, and the fine grid's spacing only about its RELOCATE_SEEDS best points (a
#: basin narrower than the coarse spacing is still met by the links' sphere meets).
RELOCATE_COARSE = 14
RELOCATE_SEEDS = 8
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
#: Most links rejected, as a share of the links (beyond it the data, not a few links, are wrong).
MAX_REJECT_SHARE = 0.25


def _most_rejected(n_links: int, n_params: int) -> int:
    """Most of ``n_links`` links a fit of ``n_params`` parameters may reject: MAX_REJECT_SHARE of them, and
    never more than the redundancy that is left to test them (half of links - params): past that, the
    links rejected could be fitted by bending the layout as well as the kept ones, and the scatter tau the
    kept ones give is that of a fit with almost no degrees of freedom (on the TIERS network with delays
    per node, 6 of the 7 degrees were rejected away and tau fell from 0.09 m to 1.5 mm)."""
    return max(min(int(MAX_REJECT_SHARE * n_links), (n_links - n_params) // 2), 0)


def reject_limits(n_links: int) -> tuple[float, float]:
    """(long, short): the studentised residuals beyond which one of ``n_links`` links is rejected, the
    one-sided normal points of REJECT_ALPHA_LONG / n_links and REJECT_ALPHA_SHORT / n_links (3.97 and 4.50
    for 28 links)."""
    from scipy.stats import norm

    k = max(int(n_links), 1)
    return float(norm.isf(REJECT_ALPHA_LONG / k)), float(norm.isf(REJECT_ALPHA_SHORT / k))


def _solve_active(
    links: LinkMeans,
    n: int,
    dim: int,
    active: BoolArray,
    asked: tuple[int, ...] | None,
    delays: DelayModel,
    rejected_in: BoolArray,
    *,
    explain: bool = True,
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
    """One solve on the active nodes: (null-space nodes or None, x, delays, cov (N, D, N, D), delay sigma,
    gauge, tau, rejected links, links used). ``explain``: try the other explanations of
    :func:`_clean_explanation` when the links kept scatter beyond their own errors."""
    used = active[links.a] & active[links.b]
    # The layout starts from the links not rejected already (an explanation tried without its NLOS links
    # starts where they do not bend it).
    start = _mds(n, links.subset(~rejected_in) if rejected_in.any() else links, active, dim)
    g = _choose_gauge(start, active, asked)
    base = _to_gauge(start, g)
    lay = _layout(n, dim, _gauge_fixed(n, dim, g), delays, active)
    a_all, b_all, m_all, s_all = links.a, links.b, links.mean, links.std_error
    rejected = rejected_in & used
    red_share = max(1.0 - lay.n_params / max(int(used.sum()), 1), 1e-3)
    d0 = np.zeros(n)
    x = base
    sel = used & ~rejected
    limits = reject_limits(int(used.sum()))
    seeds: list[BoolArray] = []
    if delays is DelayModel.NODE:
        # Per-node delays trade off against the positions, and a robust fit from the MDS start has many
        # valleys: the layout is first found with one common delay (that fit's scatter takes the delays'
        # spread), and the per-node fit starts from it.
        lay_c = _layout(n, dim, _gauge_fixed(n, dim, g), DelayModel.COMMON, active)
        x, d0, tau_c = _robust(x, d0, lay_c, links, sel, red_share, active, g)
        # The links that layout reads longest seed other explanations (:func:`_clean_explanation`): the
        # DELETION_K longest, and fewer. Its scatter tau takes the delays' spread, so none may stand out
        # at it, yet NLOS links of decimetres still read the longest.
        idx = np.flatnonzero(sel)
        e = _residual(x, d0, links.a[idx], links.b[idx], links.mean[idx])
        order = idx[np.argsort(-e / _link_sd(links.std_error[idx], tau_c))]
        for k in range(min(DELETION_K, len(order)), 0, -1):
            top = np.zeros(len(links.a), bool)
            top[order[:k]] = True
            seeds.append(rejected | top)
        x, d0, tau = _robust(x, d0, lay, links, sel, red_share, active, g, warm=tau_c)
    else:
        x, d0, tau = _robust(x, d0, lay, links, sel, red_share, active, g)
    given = rejected.copy()
    need = _links_needed(dim, delays)
    for _round in range(n + 1):
        suspects = _deletion_suspects(x, d0, lay, links, used & ~given, tau, limits, need, n)
        if not suspects.any():
            suspects = _first_suspects(x, d0, links, used & ~given, tau, limits, lay.n_params)
        rejected = given | suspects
        x, d0, tau, rejected, cov, null = _snoop(
            x, d0, lay, links, used, rejected, tau, red_share, n, limits, need
        )
        if null is not None:
            return null, x, d0, np.zeros(0), np.zeros(0), g, tau, rejected, used
        # Consensus over all the links, the rejected ones too: a node bent towards its NLOS links can hold
        # its good links out as outliers. A node that a minimal set of its links puts where more of them
        # fit (MSAC: each link costs its chi-square up to the rejection point) moves there, and the
        # rejections are decided again.
        sel = used & ~given
        w = 1.0 / _link_sd(s_all[sel], tau)
        if not (rejected & ~given).any():
            break
        x_new, d_new, moved = _consensus(
            x, d0, lay, a_all[sel], b_all[sel], m_all[sel], w, active, g, limits[0]
        )
        if not moved:
            break
        x, d0 = x_new, d_new
    if explain and _scatters(x, d0, links, used & ~rejected, lay.n_params):
        other = _clean_explanation(x, d0, lay, links, used, given, rejected, n, limits, need, seeds)
        for rej in other:
            # In this solve's gauge: the other's links choose their own gauge otherwise.
            alt = _solve_active(links, n, dim, active, g, delays, rej, explain=False)
            null_a, x_a, d_a, _, _, g_a, tau_a, rej_a, _ = alt
            at = tau_a  # the lesser of the two scatters (a winner has the lesser)
            if (
                null_a is None
                and g_a == g
                and tau_a < tau
                and int((rej_a & used).sum()) <= _most_rejected(int(used.sum()), lay.n_params)
                and _deletion_score(x_a, d_a, links, used, rej_a, at, limits)
                < _deletion_score(x, d0, links, used, rejected, at, limits)
            ):
                return alt
    # The joint covariance of every node's coordinates (N, D, N, D); 0 for those the gauge fixes.
    joint = np.zeros((n * dim, n * dim))
    flat = np.full(n * dim, -1)
    for i in np.flatnonzero(active):
        flat[i * dim : (i + 1) * dim] = lay.index[i]
    ok = flat >= 0
    joint[np.ix_(ok, ok)] = cov[np.ix_(flat[ok], flat[ok])]
    cov_n = joint.reshape(n, dim, n, dim)
    dsig = np.zeros(n)
    has = lay.delay_index >= 0
    with np.errstate(invalid="ignore"):  # a negative variance (a layout the links barely fix) stays NaN
        dsig[has] = np.sqrt(np.diag(cov)[lay.delay_index[has]])
    return None, x, d0, cov_n, dsig, g, tau, rejected, used


def _scatters(x: FloatArray, d: FloatArray, links: LinkMeans, kept: BoolArray, n_params: int) -> bool:
    """Whether the ``kept`` links scatter beyond their own errors: their chi-square at tau = 0 fails the
    test at REJECT_ALPHA_LONG (exact or clean links never do, whatever tiny tau their fit reports)."""
    return _chi2(x, d, links, kept, 0.0) > float(
        chdtri(max(int(kept.sum()) - n_params, 1), REJECT_ALPHA_LONG)
    )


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
        w = 1.0 / _link_sd(s, tau)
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
    lo, hi = x.min(axis=0), x.max(axis=0)
    pad = 0.25 * (hi - lo) + 1e-9
    lo, hi = lo - pad, hi + pad
    per_axis = RELOCATE_GRID if dim == 2 else RELOCATE_COARSE
    grid = _grid(lo, hi, per_axis)
    fine = (hi - lo) / (RELOCATE_GRID - 1)
    # 3-D: the coarse grid's best points, each searched again on the fine grid's spacing around it.
    reach = int(np.ceil((RELOCATE_GRID - 1) / (RELOCATE_COARSE - 1)))
    local = _grid(-reach * fine, reach * fine, 2 * reach + 1)
    moved = False
    out = x.copy()

    def cost(points: FloatArray, i: int, sel: BoolArray) -> FloatArray:
        r = _node_residuals(points, out, d, i, a[sel], b[sel], m[sel], w[sel])
        if loss == ROBUST_LOSS:
            rho = _long_cauchy_cost(r)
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
        if dim == 3:
            seeds = points[np.argsort(c)[:RELOCATE_SEEDS]]
            points = np.concatenate([points, (seeds[:, None] + local[None]).reshape(-1, dim)])
            c = np.concatenate([c, cost(points[len(c) :], i, sel)])
        best = int(np.argmin(c))
        if c[best] < here - FLIP_CHI2:
            out[i] = points[best]
            moved = True
    return out, moved


def _grid(lo: FloatArray, hi: FloatArray, per_axis: int) -> FloatArray:
    """The points (per_axis^D, D) of a regular grid from ``lo`` to ``hi`` (D,)."""
    axes = [np.linspace(lo[k], hi[k], per_axis) for k in range(len(lo))]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(lo))


def _leverage(j: FloatArray, cov: FloatArray) -> FloatArray:
    """Diagonal of j C j^T (rows of the whitened Jacobian j (L, P), C (P, P)): a kept link's leverage h,
    or the variance of a left-out link's prediction."""
    return np.asarray(np.einsum("ij,jk,ik->i", j, cov, j), dtype=np.float64)


def _node_residuals(
    points: FloatArray,
    x: FloatArray,
    d: FloatArray,
    i: int,
    a: IntArray,
    b: IntArray,
    m: FloatArray,
    w: FloatArray,
) -> FloatArray:
    """Whitened residuals (C, K) of node i's K links (a, b, m, w, each with i at one end) were node i at
    each of the candidate points (C, D) and every other node where x has it."""
    other = np.where(a == i, b, a)
    return np.asarray(
        (m - np.linalg.norm(points[:, None] - x[other][None], axis=-1) - d[i] - d[other]) * w,
        dtype=np.float64,
    )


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
        r = _node_residuals(points, x, d, i, a[mine], b[mine], m[mine], w[mine])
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


def _first_suspects(
    x: FloatArray,
    d: FloatArray,
    links: LinkMeans,
    sel: BoolArray,
    tau: float,
    limits: tuple[float, float],
    n_params: int,
) -> BoolArray:
    """Links the robust fit leaves far out (L,): a whitened residual beyond the limits (long, short;
    :func:`reject_limits`), largest first and at most MAX_REJECT_SHARE of the links. The robust fit has
    hardly been bent by them, so this catches several NLOS links at once, which one-at-a-time data snooping
    on a least-squares fit (that all of them bend) would mask; :func:`_snoop` then tests each again, and
    takes back those the clean fit predicts."""
    idx = np.flatnonzero(sel)
    e = _residual(x, d, links.a[idx], links.b[idx], links.mean[idx])
    z = e / _link_sd(links.std_error[idx], tau)
    out = np.zeros(len(links.a), bool)
    bad = np.flatnonzero((z > limits[0]) | (z < -limits[1]))
    bad = bad[np.argsort(-np.abs(z[bad]))][: _most_rejected(int(sel.sum()), n_params)]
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
    need: int,
) -> tuple[FloatArray, FloatArray, float, BoolArray, FloatArray, BoolArray | None]:
    """Least squares on the kept links, and one link at a time: the worst kept link is rejected while its
    studentised residual e / (sd sqrt(1 - h)) fails the one-sided tests (h its leverage); otherwise, of the
    rejected links whose prediction residual e / (sd sqrt(1 + h*)) (h* = j C j^T, the variance of the
    prediction) passes them, the best predicted that the fit with it confirms (its chi-square grows by less
    than the long limit squared) is taken back. A link without
    redundancy (h = 1: a node held by no more links than unknowns) cannot be tested and is kept. Returns x,
    delays, tau, rejected, the covariance of the parameters, and the null-space nodes
    (None when the fit determines every active node)."""
    a_all, b_all, m_all, s_all = links.a, links.b, links.mean, links.std_error
    rejected = rejected_in.copy()
    max_reject = _most_rejected(int(used.sum()), lay.n_params)
    seen: set[bytes] = set()
    updates = 0
    cov = np.zeros((0, 0))
    for _step in range(4 * len(used) + 8):
        sel = used & ~rejected
        w = 1.0 / _link_sd(s_all[sel], tau)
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
        h = _leverage(j, cov)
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
        wo = 1.0 / _link_sd(s_all[out_idx], tau)
        jo = _jacobian(x, a_all[out_idx], b_all[out_idx], wo, lay).toarray()
        eo = _residual(x, d0, a_all[out_idx], b_all[out_idx], m_all[out_idx]) * wo
        with np.errstate(invalid="ignore"):  # NaN where the covariance has lost definiteness: no fit
            zo = eo / np.sqrt(1.0 + _leverage(jo, cov))
        fits = (zo <= limits[0]) & (zo >= -limits[1])
        # The best predicted first; each taken back only if the fit with it confirms the prediction: its
        # chi-square at this tau grows by less than a link's price (the long limit squared). Along a
        # direction the links barely determine (delays per node on a weak layout) the linearised
        # prediction is so uncertain that a 0.74 m NLOS link passed it, and the fit with it bent into a
        # layout that kept every link at a scatter 0.01 m beyond their errors.
        kept_now = float(np.sum(e**2))
        back = None
        for c in out_idx[fits][np.argsort(np.abs(zo[fits]))]:
            trial = sel.copy()
            trial[c] = True
            wt = 1.0 / _link_sd(s_all[trial], tau)
            xt, dt = _fit(x, d0, lay, a_all[trial], b_all[trial], m_all[trial], wt, FINAL_LOSS)
            if _chi2(xt, dt, links, trial, tau) - kept_now <= limits[0] ** 2:
                back = int(c)
                break
        if back is None:
            break
        rejected[back] = False
    else:
        raise GeometryError("the link tests did not settle on a set of links to keep")  # pragma: no cover
    return x, d0, tau, rejected, cov, None
