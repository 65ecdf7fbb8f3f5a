"""The range contract as arrays for the solve pipeline: one run's ranges, inter-node ranges by role.

:func:`group_ranges` turns the validated tables of one run into :class:`RangeGroup` (anchor and tag indices,
times, ranges), :func:`split_inter` sorts inter-node rows by role (a node is an anchor when its id is in the
anchors table and is not a tag of the range table), and :func:`is_asynchronous` tells snapshots from
ranges that come at their own times; :func:`stale_repeats` finds the ranges of snapshots that repeat their
link's previous value while the tag moved.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray, IntArray
from uwbswarm.errors import ConfigError, DatasetError
from uwbswarm.pipeline.options import ChannelMode, SolveOptions

if TYPE_CHECKING:
    import pandas as pd

    from uwbswarm.io.biases import RangeBiases
    from uwbswarm.io.tables import Anchors

__all__ = [
    "RangeGroup",
    "anchor_index",
    "channel_blocks",
    "check_anchor_ids",
    "check_same_key",
    "group_ranges",
    "is_asynchronous",
    "keep_rows",
    "remove_biases",
    "split_inter",
    "stale_repeats",
]

#: A tag moved between two epochs when the median of its ranges' non-zero changes (same channel) exceeds
#: this, m: the 0.1 m prior noise. A tag at rest changes its ranges by noise alone, about 0.95 sigma at the
#: median (the difference of two draws): 0.03-0.05 m for LinkTrack modules in line of sight. A UAV flying
#: between waypoints changes them by more: 0.27 m at the median in the real Zhang flights (points 0.5 m
#: apart). Where a noisier radio at rest passes it, what is lost is the few ranges that quantisation repeats.
STALE_MOVE_M = 0.1


@dataclass(slots=True)
class RangeGroup:
    """The ranges of one run, as arrays (anchor and tag indices into the run's tables)."""

    key: str
    key_values: FloatArray  # (R,) epoch or t of each range
    t: FloatArray | None  # (R,) s, when the table has times
    tag: IntArray
    anchor: IntArray
    channel: IntArray | None
    r: FloatArray
    height: FloatArray | None
    inter_key: FloatArray
    inter_t: FloatArray | None
    inter_a: IntArray
    inter_b: IntArray
    inter_r: FloatArray
    pair_a: IntArray  # anchor-anchor ranges (calibration): anchor indices and ranges (m)
    pair_b: IntArray
    pair_r: FloatArray


def split_inter(
    frame: pd.DataFrame, anchor_ids: IntArray
) -> tuple[pd.DataFrame, pd.DataFrame | None, pd.DataFrame]:
    """(anchor-tag rows as range-table rows, tag-tag rows, anchor-anchor rows)."""
    a_is = np.isin(frame["node_a"].to_numpy(), anchor_ids)
    b_is = np.isin(frame["node_b"].to_numpy(), anchor_ids)
    one = a_is ^ b_is
    rows = frame[one]
    a = rows["node_a"].to_numpy()
    b = rows["node_b"].to_numpy()
    first_is = a_is[one]
    extra = rows.drop(columns=["node_a", "node_b"]).assign(
        tag_id=np.where(first_is, b, a), anchor_id=np.where(first_is, a, b)
    )
    tags = frame[~a_is & ~b_is]
    return (
        extra.reset_index(drop=True),
        (tags.reset_index(drop=True) if len(tags) else None),
        frame[a_is & b_is].reset_index(drop=True),
    )


def remove_biases(
    biases: RangeBiases,
    frame: pd.DataFrame,
    tag_tag: pd.DataFrame | None,
    pairs: pd.DataFrame | None,
    anchor_ids: IntArray,
) -> tuple[pd.DataFrame, pd.DataFrame | None, pd.DataFrame | None]:
    """The anchor-tag, tag-tag and anchor-anchor rows with the bias table's offsets removed
    (:class:`uwbswarm.io.biases.RangeBiases`: node, link and per-channel rows)."""
    return (
        biases.correct_ranges(frame, anchor_ids),
        None if tag_tag is None else biases.correct_inter(tag_tag, anchor_ids[:0], anchor_ids),
        None if pairs is None else biases.correct_inter(pairs, anchor_ids),
    )


def check_same_key(frame: pd.DataFrame, inter: pd.DataFrame, source: str, inter_source: str) -> None:
    k1 = "epoch" if "epoch" in frame.columns else "t"
    k2 = "epoch" if "epoch" in inter.columns else "t"
    if k1 != k2:
        raise ConfigError(f"{inter_source}: key column {k2!r} differs from the {k1!r} of {source}")


def check_anchor_ids(frame: pd.DataFrame, anchors: Anchors, source: str, anchors_source: str) -> None:
    ids = frame["anchor_id"].to_numpy(np.int64)
    unknown = np.setdiff1d(ids, anchors.ids)
    if len(unknown):
        rows = int(np.isin(ids, unknown).sum())
        raise DatasetError(
            f"{source}: anchor_id {', '.join(map(str, unknown.tolist()))} ({rows} rows) not in "
            f"{anchors_source} (anchor_id {', '.join(map(str, anchors.ids.tolist()))}); add the anchors or "
            "drop those rows"
        )


def group_ranges(
    frame: pd.DataFrame,
    tag_tag: pd.DataFrame | None,
    anchors: Anchors,
    key: str,
    opts: SolveOptions,
    pairs: pd.DataFrame | None = None,
) -> tuple[RangeGroup, IntArray]:
    tag_sets = [frame["tag_id"].to_numpy(np.int64)]
    if tag_tag is not None:
        tag_sets += [tag_tag["node_a"].to_numpy(np.int64), tag_tag["node_b"].to_numpy(np.int64)]
    tags = np.unique(np.concatenate(tag_sets))
    order = np.argsort(anchors.ids)
    anchor_idx = order[np.searchsorted(anchors.ids[order], frame["anchor_id"].to_numpy(np.int64))]
    tt = tag_tag if tag_tag is not None else frame.iloc[:0].rename(columns={"tag_id": "node_a"})
    return (
        RangeGroup(
            key=key,
            key_values=frame[key].to_numpy(np.float64),
            t=frame["t"].to_numpy(np.float64) if "t" in frame.columns else None,
            tag=np.searchsorted(tags, frame["tag_id"].to_numpy(np.int64)),
            anchor=anchor_idx.astype(np.int64),
            channel=frame["channel"].to_numpy(np.int64) if "channel" in frame.columns else None,
            r=frame["range_m"].to_numpy(np.float64),
            height=frame["height"].to_numpy(np.float64) if opts.height_column else None,
            inter_key=tt[key].to_numpy(np.float64) if key in tt.columns else np.zeros(0),
            inter_t=tt["t"].to_numpy(np.float64) if "t" in tt.columns else None,
            inter_a=np.searchsorted(tags, tt["node_a"].to_numpy(np.int64))
            if len(tt)
            else np.zeros(0, np.int64),
            inter_b=np.searchsorted(tags, tt["node_b"].to_numpy(np.int64))
            if len(tt)
            else np.zeros(0, np.int64),
            inter_r=tt["range_m"].to_numpy(np.float64) if len(tt) else np.zeros(0),
            pair_a=anchor_index(anchors, pairs["node_a"]) if pairs is not None else np.zeros(0, np.int64),
            pair_b=anchor_index(anchors, pairs["node_b"]) if pairs is not None else np.zeros(0, np.int64),
            pair_r=pairs["range_m"].to_numpy(np.float64) if pairs is not None else np.zeros(0),
        ),
        tags,
    )


def anchor_index(anchors: Anchors, ids: pd.Series) -> IntArray:
    order = np.argsort(anchors.ids)
    return np.asarray(order[np.searchsorted(anchors.ids[order], ids.to_numpy(np.int64))], dtype=np.int64)


def keep_rows(g: RangeGroup, keep: npt.NDArray[np.bool_]) -> None:
    g.key_values, g.tag, g.anchor, g.r = g.key_values[keep], g.tag[keep], g.anchor[keep], g.r[keep]
    if g.t is not None:
        g.t = g.t[keep]
    if g.channel is not None:
        g.channel = g.channel[keep]
    if g.height is not None:
        g.height = g.height[keep]
    good = np.isfinite(g.inter_r) & (g.inter_r > 0)
    g.inter_key, g.inter_a, g.inter_b, g.inter_r = (
        g.inter_key[good],
        g.inter_a[good],
        g.inter_b[good],
        g.inter_r[good],
    )
    if g.inter_t is not None:
        g.inter_t = g.inter_t[good]


def without_inter(g: RangeGroup) -> RangeGroup:
    """``g`` without its tag-tag ranges (``g`` itself when it has none)."""
    if not len(g.inter_r):
        return g
    return dataclasses.replace(
        g,
        inter_key=g.inter_key[:0],
        inter_t=None if g.inter_t is None else g.inter_t[:0],
        inter_a=g.inter_a[:0],
        inter_b=g.inter_b[:0],
        inter_r=g.inter_r[:0],
    )


def is_asynchronous(g: RangeGroup, dims: int) -> bool:
    """Whether each tag's ranges come at their own times (fewer per instant than a fix needs), per channel:
    two channels whose ranges share timestamps are two streams, not one snapshot of twice the ranges (the
    same anchors on two channels do not make a fix)."""
    if g.key == "epoch" or len(g.r) == 0:
        return False
    keys = [g.key_values, g.tag.astype(np.float64)]
    if g.channel is not None:
        keys.append(np.asarray(g.channel, dtype=np.float64))
    instants = np.unique(np.stack(keys), axis=1).shape[1]
    return bool(len(g.r) / instants < dims + 1)


def channel_blocks(
    g: RangeGroup, mode: ChannelMode, n_anchors: int
) -> list[tuple[int | None, npt.NDArray[np.bool_], IntArray, int]]:
    """(channel label, rows, anchor column, copies of the anchors) per block: one fused block whose columns
    are the ``n_anchors`` anchors repeated once per channel (channel-major), or one block per channel."""
    if g.channel is None:
        return [(None, np.ones(len(g.r), bool), g.anchor, 1)]
    chans = np.unique(g.channel)
    if mode is ChannelMode.EACH:
        return [(int(c), g.channel == c, g.anchor, 1) for c in chans]
    col = np.searchsorted(chans, g.channel) * n_anchors + g.anchor
    return [(None, np.ones(len(g.r), bool), col.astype(np.int64), len(chans))]


def stale_repeats(g: RangeGroup) -> npt.NDArray[np.bool_]:
    """Ranges of snapshots (epoch-keyed) equal to the link's previous one (same tag, anchor and channel, at
    the epoch before it has a range) while the tag moved: a module that lost a ranging cycle sends its last
    value again.

    A moving tag cannot keep a centimetre-quantised range identical from one epoch to the next, and the
    real Zhang 2025 flights repeat 17-18 % of their ranges that way: per-fix solves used them as new
    measurements of a place the UAV had left. The tag moved when the median of its ranges' changes that are
    not zero exceeds :data:`STALE_MOVE_M` (the repeats left out: they would hide the motion of a frame most
    of whose links repeat). A tag at rest repeats values by chance (quantisation), and those are kept: they
    are measurements. So is a frame whose every range repeats: at rest or sent again, its fix is the last
    one, and nothing tells which."""
    import pandas as pd

    out = np.zeros(len(g.r), dtype=bool)
    if g.key != "epoch" or len(g.r) < 2:
        return out
    channel = g.channel if g.channel is not None else np.zeros(len(g.r), np.int64)
    f = pd.DataFrame({"tag": g.tag, "channel": channel, "anchor": g.anchor, "epoch": g.key_values, "r": g.r})
    f = f.sort_values(["tag", "channel", "anchor", "epoch"], kind="stable")
    change = (f["r"] - f.groupby(["tag", "channel", "anchor"], sort=False)["r"].shift(1)).abs()
    motion = change.where(change > 0.0).groupby([f["tag"], f["channel"], f["epoch"]]).transform("median")
    stale = (change == 0.0) & (motion > STALE_MOVE_M)
    out[f.index[stale.to_numpy()]] = True
    return out
