"""The two directions of a two-way range merged into one measurement, and the clock a bag table uses.

Twins. A two-way range between nodes A and B is often published twice, on ``n_A/n_B`` and ``n_B/n_A``,
with the same value received a few ms apart: one measurement. Messages of the two directions pair when
each is the other's nearest by header stamp, the stamps differ by at most ``TWIN_STAMP_TOL_S``, the receive
times by at most ``TWIN_RECEIVE_TOL_S`` and the ranges are equal (float32). The pair keeps its first
receipt; a message with no twin is a measurement of its own. The inter-node table has ``node_a < node_b``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np
import pandas as pd

from uwbswarm.errors import ConfigError, DatasetError

__all__ = ["TWIN_RECEIVE_TOL_S", "TWIN_STAMP_TOL_S", "LinkMerge", "TimeSource", "merge_twins"]

#: Twin stamps lie < 0.95 ms apart in the TIERS recordings, one link's successive measurements >= 2.5 ms.
TWIN_STAMP_TOL_S = 0.0015
#: Twins are received up to ~10.3 ms apart in the TIERS recordings; a loose bound.
TWIN_RECEIVE_TOL_S = 0.020


class TimeSource(StrEnum):
    """Which time becomes ``t``: the bag's receive time or the message header stamp."""

    RECEIVE = "receive"
    HEADER = "header"

    @classmethod
    def parse(cls, value: str | TimeSource) -> TimeSource:
        """Accept the enum or its string; an unknown one lists the valid values."""
        try:
            return cls(value)
        except ValueError:
            raise ConfigError(
                f"time source {value!r} is unknown; expected one of {[m.value for m in cls]}"
            ) from None


@dataclass(frozen=True, slots=True)
class LinkMerge:
    """Directed range messages merged into measurements (the rule is in the module docstring).

    Attributes
    ----------
    table : DataFrame
        ``t_ns, node_a, node_b, range_m`` (int64 ns, ids with ``node_a < node_b``, float32 m), sorted by
        ``t_ns`` then the ids. ``t_ns`` is the first receipt's receive time or header stamp.
    n_messages : int
        Directed messages read.
    n_merged : int
        Twin pairs merged into one measurement each.
    n_single : int
        Messages without a twin, kept as measurements of their own.
    n_conflict : int
        Messages that matched a twin in time but not in value (kept unmerged).
    receive_gap_max_s, stamp_gap_max_s : float, s
        Largest receive-time and header-stamp difference within a merged pair.
    """

    table: pd.DataFrame
    n_messages: int
    n_merged: int
    n_single: int
    n_conflict: int
    receive_gap_max_s: float
    stamp_gap_max_s: float


def merge_twins(
    ranges: pd.DataFrame,
    *,
    stamp_tol_s: float = TWIN_STAMP_TOL_S,
    receive_tol_s: float = TWIN_RECEIVE_TOL_S,
    time: TimeSource | str = TimeSource.RECEIVE,
) -> LinkMerge:
    """Merge each link's two directed topics into one measurement per two-way range.

    Parameters
    ----------
    ranges : DataFrame
        ``src, dst, t_ns, stamp_ns, range_m`` as in :attr:`BagMessages.ranges`.
    stamp_tol_s, receive_tol_s : float, s
        Largest header-stamp and receive-time difference of twins.
    time : TimeSource or str
        Whether the output ``t_ns`` is the first receipt's receive time or its header stamp.

    Returns
    -------
    LinkMerge
    """
    use_stamp = TimeSource.parse(time) is TimeSource.HEADER
    stamp_tol, receive_tol = round(stamp_tol_s * 1e9), round(receive_tol_s * 1e9)
    n_merged = n_single = n_conflict = 0
    gap_receive = gap_stamp = 0
    same = ranges["src"] == ranges["dst"]
    if same.any():
        node = int(ranges.loc[same, "src"].iloc[0])
        raise DatasetError(f"a range topic names node {node} twice: a node cannot range to itself")
    src, dst = ranges["src"].to_numpy(np.int64), ranges["dst"].to_numpy(np.int64)
    stamp, recv = ranges["stamp_ns"].to_numpy(np.int64), ranges["t_ns"].to_numpy(np.int64)
    rng = ranges["range_m"].to_numpy()
    lo, hi = np.minimum(src, dst), np.maximum(src, dst)
    rev_dir = src == hi  # the b -> a copy of link (a, b)
    # One sort: by link, direction, header stamp, receive time; each link's two directions are then runs
    # (NumPy throughout: a pandas group per link cost most of a short bag's read).
    order = np.lexsort((recv, stamp, rev_dir, hi, lo))
    lo, hi, rev_dir, stamp, recv, rng = (v[order] for v in (lo, hi, rev_dir, stamp, recv, rng))
    cuts = (
        np.flatnonzero((np.diff(lo) != 0) | (np.diff(hi) != 0) | (np.diff(rev_dir.astype(np.int8)) != 0)) + 1
    )
    bounds = np.concatenate([[0], cuts, [len(lo)]])
    runs: dict[tuple[int, int], dict[bool, slice]] = {}
    for start, stop in itertools.pairwise(bounds):
        if stop > start:
            runs.setdefault((int(lo[start]), int(hi[start])), {})[bool(rev_dir[start])] = slice(start, stop)
    out_t, out_a, out_b, out_r = [], [], [], []
    empty = slice(0, 0)
    for (a, b), sides in runs.items():
        f, r = sides.get(False, empty), sides.get(True, empty)
        s_f, t_f, r_f = stamp[f], recv[f], rng[f]
        s_r, t_r, r_r = stamp[r], recv[r], rng[r]
        pair = np.zeros(len(s_f), dtype=bool)
        j = np.zeros(len(s_f), dtype=np.intp)  # fwd message i pairs with rev message j[i] where pair[i]
        if len(s_f) and len(s_r):
            j, i_of_j = _nearest(s_f, s_r), _nearest(s_r, s_f)
            pair = (
                (i_of_j[j] == np.arange(len(s_f)))
                & (np.abs(s_f - s_r[j]) <= stamp_tol)
                & (np.abs(t_f - t_r[j]) <= receive_tol)
            )
            n_conflict += 2 * int(np.sum(pair & (r_f != r_r[j])))
            pair &= r_f == r_r[j]
        if pair.any():
            gap_receive = max(gap_receive, int(np.abs(t_f[pair] - t_r[j[pair]]).max()))
            gap_stamp = max(gap_stamp, int(np.abs(s_f[pair] - s_r[j[pair]]).max()))
        # The pair keeps its first receipt: its receive time, or that message's header stamp.
        rev_first = pair & (t_r[j] < t_f) if len(s_r) else pair
        if use_stamp:
            first = np.where(rev_first, s_r[j] if len(s_r) else s_f, s_f)
        else:
            first = np.where(rev_first, t_r[j] if len(s_r) else t_f, t_f)
        rev_alone = np.ones(len(s_r), dtype=bool)
        rev_alone[j[pair]] = False
        n_merged += int(pair.sum())
        n_single += int((~pair).sum() + rev_alone.sum())
        times = np.concatenate([first, (s_r if use_stamp else t_r)[rev_alone]])
        out_t.append(times)
        out_a.append(np.full(len(times), a, np.int64))
        out_b.append(np.full(len(times), b, np.int64))
        out_r.append(np.concatenate([r_f, r_r[rev_alone]]))
    n_single -= n_conflict  # those matched in time were counted as unpaired above
    t_all, a_all, b_all, r_all = (
        np.concatenate(v) if v else np.zeros(0, dt)
        for v, dt in ((out_t, np.int64), (out_a, np.int64), (out_b, np.int64), (out_r, np.float32))
    )
    keep = np.lexsort((b_all, a_all, t_all))  # stable: equal keys keep the links' order
    table = pd.DataFrame(
        {
            "t_ns": t_all[keep].astype(np.int64),
            "node_a": a_all[keep],
            "node_b": b_all[keep],
            "range_m": r_all[keep].astype(np.float32),
        }
    )
    return LinkMerge(table, len(ranges), n_merged, n_single, n_conflict, gap_receive * 1e-9, gap_stamp * 1e-9)


def _nearest(src: np.ndarray[Any, Any], ref: np.ndarray[Any, Any]) -> np.ndarray[Any, Any]:
    """Index into sorted, non-empty ``ref`` of the value nearest each ``src`` value (ties to the earlier)."""
    k = np.searchsorted(ref, src)
    left, right = np.clip(k - 1, 0, len(ref) - 1), np.clip(k, 0, len(ref) - 1)
    return np.where(np.abs(src - ref[left]) <= np.abs(ref[right] - src), left, right)
