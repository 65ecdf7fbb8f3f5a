"""Per-fix problems from asynchronous ranges: the latest range of each link inside a time window.

Most UWB systems report each range at its own time (a tag ranges to its anchors one after the other). A
per-epoch solver needs one range per anchor at one instant; :func:`latest_in_window` forms that snapshot
at a query time ``T`` from the newest range of each link with ``T - max_age < t <= T``. A tag moving at
speed ``v`` sees ranges up to ``max_age`` old, so the snapshot mixes positions up to ``v max_age`` apart:
the window trades that motion error against the number of anchors it holds.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import ConfigError

__all__ = ["latest_age", "latest_in_window", "link_intervals", "median_link_period"]

#: Query x link cells up to which :func:`latest_in_window` answers in one vectorised search (8 MB of
#: float64 per array); larger calls (a long offline run's output grid) go link by link.
_VECTOR_CELLS = 1_000_000


def latest_in_window(
    times: npt.ArrayLike,
    links: npt.ArrayLike,
    values: npt.ArrayLike,
    query: npt.ArrayLike,
    n_links: int,
    max_age: float,
) -> FloatArray:
    """Newest value of each link not older than ``max_age`` at each query time.

    Parameters
    ----------
    times : (R,) float, s
        Time of each range (any order).
    links : (R,) int
        Link index of each range, in ``0 .. n_links - 1`` (e.g. ``tag * M + anchor``).
    values : (R,) float
        The ranges (m).
    query : (Q,) float, s
    n_links : int
    max_age : float, s
        A range at ``t`` is used at ``T`` when ``T - max_age < t <= T``.

    Returns
    -------
    (Q, n_links) float64
        NaN where the link has no range in the window.
    """
    t = np.asarray(times, dtype=np.float64)
    ln = np.asarray(links, dtype=np.int64)
    v = np.asarray(values, dtype=np.float64)
    qt = np.asarray(query, dtype=np.float64)
    if not max_age > 0:
        raise ConfigError(f"window max_age must be positive (s); got {max_age}")
    bad = (ln < 0) | (ln >= n_links)
    if bad.any():
        raise ConfigError(f"link index {int(ln[bad][0])} outside 0..{n_links - 1}")
    out = np.full((len(qt), n_links), np.nan)
    order = np.lexsort((t, ln))
    t, ln, v = t[order], ln[order], v[order]
    bounds = np.searchsorted(ln, np.arange(n_links + 1))
    if len(t) and len(qt) and len(qt) * n_links <= _VECTOR_CELLS:
        # Every (query, link) cell in one search over keys ``link * span + (t - t0)``: one sorted array of
        # all links, each link's times in their own stretch. Small calls (a live frame: one query) cost a
        # few numpy calls instead of several per link. The key of a range and of a query at the same time
        # on the same link are the same float sum, so a range at T is found at T (the window is closed).
        t0 = min(float(t.min()), float(qt.min()))
        span = max(float(t.max()), float(qt.max())) - t0 + 1.0
        links_f = np.arange(n_links, dtype=np.float64) * span
        i = np.searchsorted(ln * span + (t - t0), links_f[None, :] + (qt - t0)[:, None], side="right") - 1
        at = np.clip(i, 0, None)
        ok = (i >= bounds[:-1][None, :]) & (t[at] <= qt[:, None]) & (qt[:, None] - t[at] < max_age)
        out[ok] = v[i[ok]]
        return out
    for link in range(n_links):
        lo, hi = bounds[link], bounds[link + 1]
        if lo == hi:
            continue
        tl = t[lo:hi]
        i = np.searchsorted(tl, qt, side="right") - 1  # newest range at or before T
        ok = (i >= 0) & (qt - tl[np.clip(i, 0, None)] < max_age)
        out[ok, link] = v[lo:hi][i[ok]]
    return out


def link_intervals(times: npt.ArrayLike, links: npt.ArrayLike) -> FloatArray:
    """Intervals (s) between successive ranges of the same link, pooled over links (any order)."""
    t = np.asarray(times, dtype=np.float64)
    ln = np.asarray(links, dtype=np.int64)
    order = np.lexsort((t, ln))
    t, ln = t[order], ln[order]
    same = ln[1:] == ln[:-1]
    return np.asarray(np.diff(t)[same], dtype=np.float64)


def median_link_period(times: npt.ArrayLike, links: npt.ArrayLike) -> float | None:
    """The median of the positive :func:`link_intervals` (s), or None when no link has two ranges apart."""
    dt = link_intervals(times, links)
    dt = dt[dt > 0]
    return float(np.median(dt)) if len(dt) else None


def latest_age(times: npt.ArrayLike, links: npt.ArrayLike, share: float, cap: float) -> float | None:
    """The age (s) within which a link's latest range lies at a ``share`` of all instants, pooled over the
    links, but at most ``cap``; None when no link has two ranges apart.

    At a random instant inside a gap g since the last range, the latest range is younger than a with chance
    ``min(a, g) / g``; over a run of gaps g_i, the share of time its latest range is older than a is
    ``sum_i max(g_i - a, 0) / sum_i g_i`` (the backward recurrence time of the ranges' renewal process).
    Regular links give ``a = share x period``; Poisson ones ``-ln(1 - share)`` mean gaps (3.0 at 95 %, or
    4.3 median gaps, where a window of 1.5 median gaps misses a link 35 % of the time); a slow link among
    fast ones counts for its share of the time. The cap keeps outages (gaps of seconds) from setting it.
    """
    gaps = link_intervals(times, links)
    gaps = gaps[gaps > 0]
    if not len(gaps):
        return None
    total = float(gaps.sum())
    lo, hi = 0.0, float(gaps.max())
    for _ in range(60):  # bisection on the monotone share older than a
        mid = 0.5 * (lo + hi)
        if float(np.maximum(gaps - mid, 0.0).sum()) / total > 1.0 - share:
            lo = mid
        else:
            hi = mid
    return min(hi, cap)
