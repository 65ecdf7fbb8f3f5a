"""Which inter-node ranges were measured while the network stood still: nodes that move are found and their
links cut where the motion starts.

A network calibration needs the distances of one layout. A recording whose nodes stand still at first and
then move (robots that drive off after the survey, a node carried away) holds ranges of many layouts; the
layout at the start is the one every link saw. Each link's series is compared, bin by bin
(:data:`BIN_S`), with its level over the first :data:`REFERENCE_S` seconds::

    deviates(bin) = |median(bin) - median(reference)| > MOVE_SIGMAS * 1.2533 * sigma * sqrt(1/n_bin + 1/n_ref)

(1.2533 sigma / sqrt(n) is the standard deviation of the median of n Gaussian ranges; sigma is the link's
robust spread over the reference, never below its quantum). A single link also deviates when multipath
comes and goes (a real link can switch between modes decimetres apart while nothing moves), so a node is
said to move only when at least :data:`MOVE_SHARE` of its links deviate: its move time is the first
deviation among its links (a link along the motion changes first, one across it hardly at all; erring
early only costs static ranges). Nodes are explained greedily, the largest share of
deviating links first (the earliest among equals): once a node is found moving, its links no longer vote
for the others (a static node whose neighbours all drive off is not moving itself). Every link of a
moving node is then cut one bin before its node's move time; links between static nodes keep their whole
series.

Only the start is trusted: a node that moves and comes back is not taken to be where it started.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import BoolArray, FloatArray, IntArray
from uwbswarm.calibration.links import MAD_TO_STD, SPREAD_FLOOR_M, _quantum, usable
from uwbswarm.errors import ConfigError

__all__ = ["BIN_S", "MOVE_SHARE", "MOVE_SIGMAS", "REFERENCE_S", "StaticParts", "static_parts"]

#: Reference window at the start of each link, s: the 2 s within which a survey can count on every node
#: standing still (the held-out recordings promise 5 s), long enough for 8 ranges at 4 Hz.
REFERENCE_S = 2.0
#: Bin length, s: a robot moving at 0.1 m/s or more moves a link by up to 0.1 m a bin, which the test
#: below sees at the 4-8 Hz of a network link.
BIN_S = 1.0
#: A bin deviates beyond this many standard deviations of the difference of two medians (a Gaussian
#: deviation beyond 5 sigma happens once in 1.7 million bins: never in a recording by chance alone).
MOVE_SIGMAS = 5.0
#: Share of a node's links that must deviate for the node to be moving (a majority: multipath that
#: switches modes on one link, or on a few, does not move a node).
MOVE_SHARE = 0.5
#: Fewest ranges in a bin or in the reference for a test.
MIN_RANGES = 3


@dataclass(frozen=True, slots=True)
class StaticParts:
    """What :func:`static_parts` returns.

    Attributes
    ----------
    keep : (R,) bool
        Ranges measured while both their nodes stood still.
    moving : (N,) bool
        Nodes found moving.
    moved_at : (N,) float64, s
        When each moving node started moving (on the table's clock); NaN for the others.
    link_a, link_b : (L,) int64
        Every link (node indices, ``a < b``, the order of :func:`uwbswarm.calibration.link_means`).
    link_cut : (L,) float64, s
        Time from which a link's ranges are left out; inf for a link kept whole.
    link_deviates : (L,) bool
        Links whose level left their start's (whether or not a node moved).
    """

    keep: BoolArray
    moving: BoolArray
    moved_at: FloatArray
    link_a: IntArray
    link_b: IntArray
    link_cut: FloatArray
    link_deviates: BoolArray


def _first_deviation(t: FloatArray, r: FloatArray) -> float:
    """Start of the first bin whose median leaves the reference level (inf if none), s."""
    t0 = float(t[0])
    ref = r[t < t0 + REFERENCE_S]
    if len(ref) < MIN_RANGES:
        ref = r[:MIN_RANGES]
    if len(ref) < MIN_RANGES:
        return float("inf")
    level = float(np.median(ref))
    sigma = max(MAD_TO_STD * float(np.median(np.abs(ref - level))), _quantum(np.sort(r)), SPREAD_FLOOR_M)
    start = t0 + max(REFERENCE_S, float(t[len(ref) - 1] - t0))
    edges = np.arange(start, float(t[-1]) + BIN_S, BIN_S)
    which = np.searchsorted(edges, t, side="right") - 1
    for k in range(len(edges)):
        sel = which == k
        n_bin = int(sel.sum())
        if n_bin < MIN_RANGES:
            continue
        tol = MOVE_SIGMAS * 1.2533 * sigma * np.sqrt(1.0 / n_bin + 1.0 / len(ref))
        if abs(float(np.median(r[sel])) - level) > tol:
            return float(edges[k])
    return float("inf")


def static_parts(
    t: npt.ArrayLike, node_a: npt.ArrayLike, node_b: npt.ArrayLike, range_m: npt.ArrayLike, n_nodes: int
) -> StaticParts:
    """The ranges of the network's starting layout (see the module docstring).

    Parameters
    ----------
    t : (R,) float, s
        Time of each range.
    node_a, node_b : (R,) int
        Node indices in 0 .. n_nodes - 1.
    range_m : (R,) float, m
        Ranges that are not :func:`uwbswarm.calibration.links.usable` are not looked at (and kept: the
        link means drop them).
    n_nodes : int

    Returns
    -------
    StaticParts
    """
    tt = np.asarray(t, dtype=np.float64)
    a = np.asarray(node_a, dtype=np.int64)
    b = np.asarray(node_b, dtype=np.int64)
    r = np.asarray(range_m, dtype=np.float64)
    if not (tt.shape == a.shape == b.shape == r.shape):
        raise ConfigError(
            f"t, node_a, node_b and range_m have shapes {tt.shape}, {a.shape}, {b.shape}, {r.shape}"
        )
    if not np.isfinite(tt).all():
        row = int(np.flatnonzero(~np.isfinite(tt))[0])
        raise ConfigError(f"range {row} has time {tt[row]}; times must be finite")
    ok = usable(r)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = lo * n_nodes + hi
    links = np.unique(key[ok])
    la, lb = (links // n_nodes).astype(np.int64), (links % n_nodes).astype(np.int64)
    first = np.full(len(links), np.inf)
    for k, lk in enumerate(links.tolist()):
        sel = np.flatnonzero(ok & (key == lk))
        order = sel[np.argsort(tt[sel], kind="stable")]
        first[k] = _first_deviation(tt[order], r[order])
    moving = np.zeros(n_nodes, bool)
    moved_at = np.full(n_nodes, np.nan)
    # Greedy explanation: the node with the largest share of deviating links (the earliest among equals)
    # moves; its links stop voting for the others.
    while True:
        best, rank = -1, (0.0, 0.0)
        for i in range(n_nodes):
            if moving[i]:
                continue
            mine = ((la == i) | (lb == i)) & ~moving[np.where(la == i, lb, la)]
            if not mine.any():
                continue
            times = np.sort(first[mine])
            share = float(np.mean(np.isfinite(times)))
            if share < MOVE_SHARE:
                continue
            # When: the earliest deviation of any of its links, the explained ones too (a link to a node
            # that moved earlier may have seen this one move first; erring early only costs static ranges).
            at = float(np.min(first[(la == i) | (lb == i)]))
            if best < 0 or (share, -at) > rank:
                best, rank = i, (share, -at)
        if best < 0:
            break
        moving[best] = True
        moved_at[best] = -rank[1]
    cut_node = np.where(moving, moved_at - BIN_S, np.inf)
    link_cut = np.minimum(cut_node[la], cut_node[lb])
    cut_of = np.full(n_nodes * n_nodes, np.inf)
    cut_of[links] = link_cut
    keep = ~(ok & (tt >= cut_of[key]))
    return StaticParts(keep, moving, moved_at, la, lb, link_cut, np.isfinite(first))
