"""Sets of links left out together in a network calibration: NLOS links that mask one another.

One link at a time, data snooping (:func:`uwbswarm.calibration.network_robust._snoop`) misses NLOS links
that bend a fit together, or that delays per node absorb. Here sets of up to :data:`DELETION_K` links are
scored together on the model linearised at a fit (:func:`_deletion_suspects`), and other sets to reject are
proposed where the fit keeps its links at a scatter beyond their own errors (:func:`_clean_explanation`),
each judged by one score (:func:`_deletion_score`): the kept links' chi-square plus a price per link left
out, the long rejection limit squared (:func:`uwbswarm.calibration.network_robust.reject_limits`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import chdtri

from uwbswarm.arrays import BoolArray, FloatArray, IntArray
from uwbswarm.calibration.links import LinkMeans
from uwbswarm.calibration.network_model import (
    FINAL_LOSS,
    _chi2,
    _fit,
    _jacobian,
    _Layout,
    _link_sd,
    _residual,
)

__all__ = ["DELETION_K", "DELETION_SETS", "DELETION_TRIES", "REJECT_ALPHA_LONG", "REJECT_ALPHA_SHORT"]

#: Chance that a network of good links loses one of them to the test for links that read long (the
#: family-wise level, split over the links: Bonferroni). One-sided, because NLOS and multipath only ever
#: lengthen a range (Baarda's data snooping, with the level per network rather than per link: a
#: calibration runs once, and a good link lost is a link of information thrown away).
REJECT_ALPHA_LONG = 1e-3
#: The same for links that read short: no path is shorter than the direct one, so only a gross fault reads
#: short; ten times rarer.
REJECT_ALPHA_SHORT = 1e-4

#: Most links the subset search of :func:`_deletion_suspects` leaves out together (every set of up to this
#: many is scored), and the most sets it scores (fewer links out once the sets would be more).
DELETION_K = 3
DELETION_SETS = 200_000
#: Sets the subset search refits exactly, the best by their linearised score (a few: the fit is small).
DELETION_TRIES = 8


def _deletion_suspects(
    x: FloatArray,
    d: FloatArray,
    lay: _Layout,
    links: LinkMeans,
    sel: BoolArray,
    tau: float,
    limits: tuple[float, float],
    need: int,
    n: int,
) -> BoolArray:
    """The set of up to DELETION_K links whose removal best explains the robust fit's residuals (L,).

    On the model linearised at (x, d) with whitened residuals e (L,), Jacobian J and residual projection
    Q = I - J (J^T J)^-1 J^T, leaving the set S out of the least-squares fit lowers its chi-square
    T = e^T Q e by ``e_S'^T Q_SS^-1 e_S'`` (e' = Q e, exact for a linear model), and the links' biases are
    estimated as ``Q_SS^-1 e_S'``. Every set of up to DELETION_K links is scored ``T_S + |S| c^2``, c the
    long rejection limit (:func:`reject_limits`: the price of a link left out, so that a good link is not
    worth it), among the sets whose estimated biases are all positive (NLOS only lengthens a range) and that
    leave each node more than ``need`` links; the DELETION_TRIES best are refitted without their links, and
    the lowest exact score wins if the links it keeps pass the chi-square test at REJECT_ALPHA_LONG.

    One link at a time (:func:`_snoop`) masks: with per-node delays a network of 8 nodes has 7 links of
    redundancy, and three NLOS links bend a fit enough to hide one another; scored together they stand
    out. :func:`_snoop` then tests each link again.
    """
    from itertools import combinations

    idx = np.flatnonzero(sel)
    out = np.zeros(len(links.a), bool)
    a, b = links.a[idx], links.b[idx]
    w = 1.0 / _link_sd(links.std_error[idx], tau)
    e = _residual(x, d, a, b, links.mean[idx]) * w
    j = _jacobian(x, a, b, w, lay).toarray()
    info = j.T @ j
    if np.linalg.matrix_rank(info) < info.shape[0]:
        return out
    q = np.eye(len(idx)) - j @ np.linalg.solve(info, j.T)
    e = q @ e  # the least-squares residuals one Gauss-Newton step from (x, d)
    t_full = float(e @ e)
    price = limits[0] ** 2
    deg = np.bincount(a, minlength=n) + np.bincount(b, minlength=n)
    best = t_full
    found: list[tuple[float, IntArray]] = []  # (linearised score, set) of the best sets of each size
    for k in range(1, DELETION_K + 1):
        if math.comb(len(idx), k) > DELETION_SETS or best <= k * price:
            break
        sets = np.array(list(combinations(range(len(idx)), k)), dtype=np.int64)
        # No node the set touches may keep `need` links or fewer.
        lost = np.zeros((len(sets), n), np.int64)
        rows = np.repeat(np.arange(len(sets)), k)
        np.add.at(lost, (rows, a[sets].ravel()), 1)
        np.add.at(lost, (rows, b[sets].ravel()), 1)
        sets = sets[((deg[None, :] - lost > need) | (lost == 0)).all(axis=1)]
        if len(sets) == 0:
            continue
        qs = q[sets[:, :, None], sets[:, None, :]]  # (S, k, k)
        es = e[sets]
        ok = np.linalg.det(qs) > 1e-9  # a set the others cannot check (its links explain each other)
        bias = np.full(es.shape, -1.0)
        bias[ok] = np.linalg.solve(qs[ok], es[ok][:, :, None])[:, :, 0]
        drop = np.einsum("sk,sk->s", es, bias)
        score = np.where(ok & (bias > 0).all(axis=1), t_full - drop + k * price, np.inf)
        top = np.argsort(score)[:DELETION_TRIES]
        found += [(float(score[i]), sets[i]) for i in top if np.isfinite(score[i])]
        best = min(best, float(score[top[0]]))
    # The linearisation at a fit the NLOS links bent is rough: the best few sets are refitted without
    # their links, and the lowest exact score wins. It must explain the rest: the links kept pass the
    # chi-square test (a network whose links misfit everywhere, as real ones with antenna patterns can, is
    # not a few NLOS links; it is left to the one-at-a-time tests).
    m_sel = links.mean[idx]
    chosen, low = None, t_full
    for _, cand in sorted(found, key=lambda f: f[0])[:DELETION_TRIES]:
        keep = np.ones(len(idx), bool)
        keep[cand] = False
        xk, dk = _fit(x, d, lay, a[keep], b[keep], m_sel[keep], w[keep], FINAL_LOSS)
        rest = _residual(xk, dk, a[keep], b[keep], m_sel[keep]) * w[keep]
        t_kept = float(rest @ rest)
        limit = chdtri(max(int(keep.sum()) - info.shape[0], 1), REJECT_ALPHA_LONG)
        if t_kept <= limit and t_kept + len(cand) * price < low:
            chosen, low = cand, t_kept + len(cand) * price
    if chosen is not None:
        out[idx[chosen]] = True
    return out


def _clean_explanation(
    x: FloatArray,
    d0: FloatArray,
    lay: _Layout,
    links: LinkMeans,
    used: BoolArray,
    given: BoolArray,
    rejected: BoolArray,
    n: int,
    limits: tuple[float, float],
    need: int,
    seeds: list[BoolArray],
) -> list[BoolArray]:
    """Other sets of links to reject, where the fit at hand keeps its links at a scatter tau beyond their
    own errors: each is solved afresh without them, and wins when its kept links' deletion score
    (:func:`_deletion_score`, at the lesser tau of the two) is the lower.

    Per-node delays on a weak layout can absorb NLOS links: the fit bends until their misfit is spread
    thinly over every link, tau grows to cover it (0.11 m in one simulated network whose link means are
    good to 7 mm), and at that tau no link stands out and no subset is worth its price. The sets:

    * up to DELETION_K links beyond those rejected, then afresh, scored at the links' own errors (tau = 0:
      :func:`_deletion_suspects`, with its exact refits at the fit at hand);
    * ``seeds``, such as the links that the layout with one common delay (where the per-node fit starts)
      leaves far out: the link tests of the fresh solve take back those the per-node delays explain.

    A fresh solve, not a refit from here: from a layout bent by the NLOS links a local fit stays in the
    valley it is in. Real links that scatter beyond their means' errors everywhere (antenna patterns: TIERS
    case 4's 0.09 m) keep their tau whatever few are removed, so there the fit at hand stands. The fresh
    solves, the gauge and the acceptance are the caller's
    (:func:`uwbswarm.calibration.network_robust._solve_active`)."""
    out = [rej for rej in seeds if (rej & used & ~rejected).any()]
    for base in (rejected, given):
        suspects = _deletion_suspects(x, d0, lay, links, used & ~base, 0.0, limits, need, n)
        if suspects.any() and not any(np.array_equal(base | suspects, o) for o in out):
            out.append(base | suspects)
    return out


def _deletion_score(
    x: FloatArray,
    d: FloatArray,
    links: LinkMeans,
    used: BoolArray,
    rejected: BoolArray,
    tau: float,
    limits: tuple[float, float],
) -> float:
    """The kept links' chi-square at scatter ``tau`` plus the long limit squared per rejected link (the
    score of :func:`_deletion_suspects`)."""
    return _chi2(x, d, links, used & ~rejected, tau) + limits[0] ** 2 * int((used & rejected).sum())
