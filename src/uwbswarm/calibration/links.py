"""Inter-node ranges condensed to one robust mean per link, with its standard error.

A static network measures each link hundreds of times; the positions only see the links' means. Real
links are often multimodal (a second path that comes and goes adds a mode a few decimetres long), so each
link's location starts at the middle of the shortest interval that holds a quarter of its ranges (the
densest mode, even when it holds less than half of them), with the robust sigma of that interval's width (a
quarter of Gaussian ranges lie within ±0.319 sigma); while the ranges below that mode's clip still hold a
quarter of the link, the mode is looked for among them (a reflected path only ever reads long, so the
shortest mode of substance is the direct path); the mean is then taken over the ranges within
:data:`CLIP_SIGMAS` such sigmas of it. On Gaussian ranges that is the plain mean (nothing is clipped), with
its full efficiency, which the median or the mode alone would lose; a second mode or a burst of wrong
ranges does not drag it. Its standard error is the spread of the kept ranges over the square root of their
count. Links measured too few times to have a spread take the default range sigma.

Ranges are often quantised (the TIERS bags hold 1/64 m steps printed to 1 cm; LinkTrack reports
millimetres): when a quarter or half of a link's ranges share one value, the interval width and the MAD are
zero although the ranges spread over several steps. The robust sigma is therefore never taken below the
link's quantum (the smallest gap between its distinct values), and the clip is refined on the kept ranges'
own standard deviation until the kept set stops changing, so that a link of rounded ranges keeps its full
spread and its plain mean rather than the single most frequent value with a vanishing standard error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import BoolArray, FloatArray, IntArray
from uwbswarm.errors import ConfigError
from uwbswarm.estimate import DEFAULT_SIGMA_M, RATED_RANGE_M

__all__ = ["CLIP_SIGMAS", "MAD_TO_STD", "MAX_RANGE_M", "LinkMeans", "link_means", "usable"]

#: Median absolute deviation to standard deviation for Gaussian ranges.
MAD_TO_STD = 1.4826
#: Share of a link's ranges in the interval that finds its mode.
MODE_SHARE = 0.25
#: Width of the shortest interval holding that share of Gaussian samples, in sigmas (2 x 0.3186).
MODE_SIGMAS = 0.637
#: Ranges farther than this many robust sigmas from their link's median are left out of its mean (a
#: Gaussian range lies beyond 3.5 sigma once in 2,000: the mean loses nothing on clean data).
CLIP_SIGMAS = 3.5
#: Fewest ranges of a link from which its own spread is taken; below, the default sigma.
MIN_FOR_SPREAD = 5
#: Smallest spread of one range, m: a millimetre, below any UWB ranging resolution (the LinkTrack quantum
#: is about 2 cm), so that noise-free data still gives finite weights.
SPREAD_FLOOR_M = 1e-3
#: Longest range taken, m: the modules' rated ranging distance (:data:`uwbswarm.estimate.RATED_RANGE_M`, as
#: every estimator and the plausibility checks use it); a longer one is a gross fault, not a measurement.
MAX_RANGE_M = RATED_RANGE_M
#: Gaps between distinct ranges below this are float rounding, not quantisation, m (float32 ranges of tens of
#: metres differ by 1e-6 m in their last bit).
QUANTUM_TOL_M = 1e-5
#: Refinements of the clip on the kept ranges' standard deviation (each moves a clip that started at an
#: underestimated sigma most of the way: from 2 sigma to 3.2, 3.46, 3.5).
CLIP_PASSES = 5


@dataclass(frozen=True, slots=True)
class LinkMeans:
    """One row per link between two nodes (node indices, ``a < b``).

    Attributes
    ----------
    a, b : (L,) int64
        Node indices.
    mean : (L,) float64, m
        Robust mean of the link's ranges.
    std_error : (L,) float64, m
        Standard error of that mean.
    spread : (L,) float64, m
        Standard deviation of one range of the link (robust).
    n : (L,) int64
        Ranges in the mean.
    n_total : (L,) int64
        Finite positive ranges of the link.
    """

    a: IntArray
    b: IntArray
    mean: FloatArray
    std_error: FloatArray
    spread: FloatArray
    n: IntArray
    n_total: IntArray

    def subset(self, keep: BoolArray) -> LinkMeans:
        """The links where ``keep`` (L,) holds."""
        return LinkMeans(
            self.a[keep], self.b[keep], self.mean[keep], self.std_error[keep], self.spread[keep],
            self.n[keep], self.n_total[keep],
        )  # fmt: skip


def usable(range_m: FloatArray) -> BoolArray:
    """(R,) ranges that are finite, positive and within MAX_RANGE_M."""
    return np.asarray(np.isfinite(range_m) & (range_m > 0) & (range_m < MAX_RANGE_M), dtype=bool)


def _densest(x: FloatArray, h: int) -> tuple[float, float]:
    """(middle, width) of the shortest interval holding ``h`` of the sorted samples ``x``."""
    widths = x[h - 1 :] - x[: len(x) - h + 1]
    i = int(np.argmin(widths))
    return 0.5 * float(x[i] + x[i + h - 1]), float(widths[i])


def _quantum(x: FloatArray) -> float:
    """Smallest gap between distinct sorted samples (0 for fewer than two distinct values), m."""
    gaps = np.diff(x)
    gaps = gaps[gaps > QUANTUM_TOL_M]
    return float(gaps.min()) if len(gaps) else 0.0


def link_means(
    node_a: npt.ArrayLike, node_b: npt.ArrayLike, range_m: npt.ArrayLike, n_nodes: int
) -> LinkMeans:
    """Robust per-link means of ranges between ``n_nodes`` nodes.

    Parameters
    ----------
    node_a, node_b : (R,) int
        Node indices in 0 .. n_nodes - 1, distinct per row (either order).
    range_m : (R,) float, m
        NaN, infinite, zero and negative ranges, and ranges beyond MAX_RANGE_M, are left out.
    n_nodes : int

    Returns
    -------
    LinkMeans
    """
    a = np.asarray(node_a, dtype=np.int64)
    b = np.asarray(node_b, dtype=np.int64)
    r = np.asarray(range_m, dtype=np.float64)
    if not (a.shape == b.shape == r.shape):
        raise ConfigError(f"node_a, node_b and range_m have shapes {a.shape}, {b.shape}, {r.shape}")
    if len(a) and (min(a.min(), b.min()) < 0 or max(a.max(), b.max()) >= n_nodes or (a == b).any()):
        raise ConfigError(f"node indices must be distinct pairs in 0..{n_nodes - 1}")
    ok = usable(r)
    lo, hi, r = np.minimum(a, b)[ok], np.maximum(a, b)[ok], r[ok]
    key = lo * n_nodes + hi
    order = np.argsort(key, kind="stable")
    key, r = key[order], r[order]
    links, start, counts = np.unique(key, return_index=True, return_counts=True)
    rows = []
    for s, c in zip(start.tolist(), counts.tolist(), strict=True):
        x = np.sort(r[s : s + c])
        if c < MIN_FOR_SPREAD:
            keep, spread = x, DEFAULT_SIGMA_M
        else:
            floor = max(_quantum(x), SPREAD_FLOOR_M)
            h = max(int(np.ceil(MODE_SHARE * c)), 2)
            centre, width = _densest(x, h)
            spread = max(width / MODE_SIGMAS, floor)
            below = x[x < centre - CLIP_SIGMAS * spread]
            while len(below) >= h:
                centre, width = _densest(below, h)
                spread = max(width / MODE_SIGMAS, floor)
                below = below[below < centre - CLIP_SIGMAS * spread]
            # The quarter's width is a rough sigma: refine centre and sigma on the mode's own ranges.
            mode = x[np.abs(x - centre) <= CLIP_SIGMAS * spread]
            centre = float(np.median(mode))
            spread = max(MAD_TO_STD * float(np.median(np.abs(mode - centre))), floor)
            keep = x[np.abs(x - centre) <= CLIP_SIGMAS * spread]
            for _pass in range(CLIP_PASSES):
                if len(keep) < MIN_FOR_SPREAD:
                    break
                centre = float(keep.mean())
                spread = max(float(keep.std(ddof=1)), floor)
                again = x[np.abs(x - centre) <= CLIP_SIGMAS * spread]
                if len(again) == len(keep):
                    break
                keep = again
        mean = float(keep.mean())
        if len(keep) >= MIN_FOR_SPREAD:
            spread = max(float(keep.std(ddof=1)), SPREAD_FLOOR_M)
        rows.append((mean, spread / np.sqrt(len(keep)), spread, len(keep), c))
    arr = np.array(rows, dtype=np.float64).reshape(-1, 5)
    return LinkMeans(
        (links // n_nodes).astype(np.int64),
        (links % n_nodes).astype(np.int64),
        arr[:, 0],
        arr[:, 1],
        arr[:, 2],
        arr[:, 3].astype(np.int64),
        arr[:, 4].astype(np.int64),
    )
