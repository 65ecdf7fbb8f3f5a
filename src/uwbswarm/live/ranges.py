"""One decoded frame to the tag x anchor range matrix the live estimator takes; anchors from SETTING_FRAME0.

The rows come from :func:`uwbswarm.protocol.ranges.ranges_from_frames`, the one place where frames become
ranges, so the live path numbers tags and anchors exactly as ``uwbswarm decode`` writes them: in
ANCHOR_FRAME0 and TAG_FRAME0 LinkTrack anchor A_j is ``anchor_id`` j + 1 and a tag is its block's id byte
(vendor view, a device's stream) or block k + 1 (positional view, the Zhang 2025 captures); NODE frames keep
the modules' own ids. See that module for the full table.

Which anchor a distance belongs to
----------------------------------
A row's ``anchor_id`` is looked up in the anchors table by id: the Zhang 2025 tables (anchors 1..8) fit
ANCHOR_FRAME0 as they are. A distance to an anchor id the table does not have is a configuration error
(:class:`~uwbswarm.errors.ConfigError` naming the frame, the id and the table's ids), not a silent drop: a
table numbered 0..7 read against ANCHOR_FRAME0 would otherwise put every range on the wrong anchor.
:func:`anchors_from_setting` numbers the anchors a device reports the same way (A_j -> j + 1).

In the vendor view a frame may repeat a block id byte; only the first such block is kept for the matrix and
the others are counted in :attr:`FrameRanges.dropped`. Inter-node ranges (NODE blocks whose role is TAG) are
kept in :attr:`FrameRanges.peers`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray, IntArray
from uwbswarm.errors import ConfigError
from uwbswarm.protocol import SettingFrame0
from uwbswarm.protocol.ranges import RangingFrames, ranges_from_frames
from uwbswarm.protocol.view import View
from uwbswarm.protocol.wire import FrameType

if TYPE_CHECKING:
    from uwbswarm.live.sources import RangeRows

__all__ = ["FrameRanges", "anchors_from_setting", "frame_ranges", "rows_ranges"]

#: Raw SETTING_FRAME0 value for "no coordinate", metres (int24 0x800260 / 1000), and a tolerance.
_INVALID_SETTING_M = -8388.0
_ANCHORS_PER_GROUP = 10


@dataclass(frozen=True, slots=True)
class FrameRanges:
    """The ranges one frame carries, as a tag x anchor matrix.

    Attributes
    ----------
    tag_ids : (K,) int64
        Tags the frame has ranges for (anchor or inter-node), in increasing id order.
    ranges : (K, M) float64, m
        Tag k to the m-th anchor of the table (the order of ``anchor_ids``), NaN where the frame has none.
    local_time_ms : int or None
        The frame's local clock, milliseconds.
    dropped : int
        Rows left out of the matrix: repeats of a (tag, anchor) pair in one frame (vendor view).
    peers : tuple of (tag id, other tag id, range m)
        Inter-node ranges reported by the frame's node.
    """

    tag_ids: IntArray
    ranges: FloatArray
    local_time_ms: int | None
    dropped: int = 0
    peers: tuple[tuple[int, int, float], ...] = ()


def _columns_of(anchor_ids: IntArray, wanted: IntArray, frame_type: int) -> IntArray:
    """Column of each wanted anchor id in the table; ConfigError naming the first id the table lacks."""
    order = np.argsort(anchor_ids, kind="stable")
    ref = anchor_ids[order]
    pos = np.minimum(np.searchsorted(ref, wanted), max(len(ref) - 1, 0))
    found = ref[pos] == wanted if len(ref) else np.zeros(len(wanted), dtype=bool)
    if not found.all():
        missing = sorted({int(a) for a in wanted[~found]})
        name = FrameType(frame_type).name
        hint = (
            f" ({name} anchor_id j + 1 is LinkTrack anchor A_j, as in the dataset tables)"
            if frame_type in (FrameType.ANCHOR_FRAME0, FrameType.TAG_FRAME0)
            else f" ({name} names anchors by their module id)"
        )
        raise ConfigError(
            f"{name} has ranges to anchor_id {missing}, which the anchors table (anchor_id "
            f"{sorted(int(a) for a in anchor_ids)}) does not have{hint}"
        )
    cols: IntArray = order[pos]
    return cols


def frame_ranges(
    frame: object, anchor_ids: npt.ArrayLike, view: View | str = View.VENDOR
) -> FrameRanges | None:
    """The ranges of a ranging frame, or None for any other frame (settings, errors, data...).

    Parameters
    ----------
    frame : a decoded frame
        ANCHOR_FRAME0, TAG_FRAME0, NODE_FRAME2/3/4/5 or AOA_NODE_FRAME0 give ranges; others give None.
    anchor_ids : (M,) int
        The anchors table's ids, in the order of the matrix columns.
    view : View or str
        ANCHOR_FRAME0 view (default vendor, as a device's stream is read; :mod:`uwbswarm.protocol.view`).

    Raises
    ------
    ConfigError
        The table is empty, or the frame has a range to an anchor id the table lacks (module notes).
    """
    ids = np.asarray(anchor_ids, dtype=np.int64).reshape(-1)
    if ids.size < 1:
        raise ConfigError("frame_ranges needs at least one anchor; the anchors table is empty")
    rf = RangingFrames.from_frames([frame])
    if len(rf) == 0:
        return None
    rows = ranges_from_frames(rf, view)
    a = rows.anchor
    local_ms = int(rf.local_time_ms[0])
    inter = rows.inter
    # A node that reports only inter-node ranges still gets a (NaN) row: the cooperative solve uses them.
    tags = np.unique(np.concatenate([a.tag_id, inter.node_a]))
    k = np.searchsorted(tags, a.tag_id)
    m = _columns_of(ids, a.anchor_id, int(rf.frame_type[0]))
    ranges = np.full((tags.size, ids.size), np.nan)
    # One value per (tag, anchor): the first row of a repeated pair (a repeated id byte) wins.
    _, first = np.unique(k * ids.size + m, return_index=True)
    ranges[k[first], m[first]] = a.range_m[first]
    dropped = len(a) - int(first.size)
    peers = tuple(zip(inter.node_a.tolist(), inter.node_b.tolist(), inter.range_m.tolist(), strict=True))
    return FrameRanges(tags.astype(np.int64), ranges, None if local_ms < 0 else local_ms, dropped, peers)


def anchors_from_setting(frame: SettingFrame0) -> tuple[IntArray, FloatArray]:
    """Anchor ids and positions a SETTING_FRAME0 reports (invalid coordinates left out).

    Returns
    -------
    ids : (A,) int64
        ``10 * anchor_group_index + i + 1`` for the frame's i-th anchor: LinkTrack anchor A_j is
        ``anchor_id`` j + 1, as in ANCHOR_FRAME0 rows.
    positions : (A, 3) float64, m
    """
    ids: list[int] = []
    rows: list[tuple[float, ...]] = []
    for i, xyz in enumerate(frame.anchors_m):
        if any(abs(c - _INVALID_SETTING_M) < 0.5 for c in xyz):
            continue
        ids.append(_ANCHORS_PER_GROUP * frame.anchor_group_index + i + 1)
        rows.append(tuple(xyz))
    return np.array(ids, dtype=np.int64), np.array(rows, dtype=np.float64).reshape(-1, 3)


def rows_ranges(rows: RangeRows, anchor_ids: npt.ArrayLike) -> FrameRanges | None:
    """The tag x anchor matrix of a bag replay's rows (:class:`~uwbswarm.live.sources.RangeRows`).

    An inter-node row with one node in ``anchor_ids`` is an anchor range of the other node; one with
    neither is an inter-tag range (``peers``); one between two anchors is left out. Anchor-tag rows with an
    anchor the table lacks end the run, as for frames.
    """
    ids = np.asarray(anchor_ids, dtype=np.int64).reshape(-1)
    a_in, b_in = np.isin(rows.node_a, ids), np.isin(rows.node_b, ids)
    one = a_in ^ b_in
    tag = np.concatenate([rows.tag_id, np.where(a_in, rows.node_b, rows.node_a)[one]])
    anchor = np.concatenate([rows.anchor_id, np.where(a_in, rows.node_a, rows.node_b)[one]])
    rng = np.concatenate([rows.range_m, rows.inter_m[one]])
    peer = ~a_in & ~b_in
    if not tag.size and not peer.any():
        return None
    unknown = ~np.isin(anchor, ids)
    if unknown.any():
        raise ConfigError(
            f"a range to anchor {int(anchor[unknown][0])}, which the anchors table lacks "
            f"(anchor_id {', '.join(map(str, ids.tolist()))})"
        )
    tags = np.unique(np.concatenate([tag, rows.node_a[peer]]))
    ranges = np.full((tags.size, ids.size), np.nan)
    order = np.argsort(ids)
    k, m = np.searchsorted(tags, tag), order[np.searchsorted(ids[order], anchor)]
    _, first = np.unique(k * ids.size + m, return_index=True)
    ranges[k[first], m[first]] = rng[first]
    peers = tuple(
        zip(rows.node_a[peer].tolist(), rows.node_b[peer].tolist(), rows.inter_m[peer].tolist(), strict=True)
    )
    return FrameRanges(tags.astype(np.int64), ranges, None, int(tag.size - first.size), peers)
