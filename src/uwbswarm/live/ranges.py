"""From decoded NLink frames to a tag x anchor range matrix, and anchor positions from SETTING_FRAME0.

Which anchor a distance belongs to
----------------------------------
A LinkTrack numbers its anchors A0, A1, ...: ANCHOR_FRAME0 and TAG_FRAME0 carry distances to A0..A7 in
slots 0..7, and NODE_FRAME2/3 blocks name the anchor by its id byte. uwbswarm maps LinkTrack anchor ``A_j``
to the ``j``-th anchor of the anchors table in increasing id order, so a table numbered 0..7 (LinkTrack's
own numbering) and one numbered 1..8 (the Zhang 2025 dataset) both work. A distance to an anchor the table
does not have is dropped and counted in :attr:`FrameRanges.dropped`.

A distance of 0 on the wire means "no distance" (NaN here). In ANCHOR_FRAME0 the tags are by default the
valid blocks (id byte not 0xFF, the vendor's view), identified by their id byte; a block repeating an id
already seen in the frame is dropped. With ``by_block=True`` block k is tag k whatever its id byte (the
positional view), which is how the Zhang et al. 2025 captures must be read: their id bytes are not UAV ids.

In NODE_FRAME2/3 a block whose role is TAG is a range to another UAV (an inter-UAV range, kept in
:attr:`FrameRanges.peers`); every other block (ANCHOR, or NODE as DR modes report) is an anchor range.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from uwbswarm.errors import ConfigError
from uwbswarm.protocol import AnchorFrame0, NodeFrame2, NodeFrame3, Role, SettingFrame0, TagFrame0

__all__ = ["FrameRanges", "anchors_from_setting", "frame_ranges"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: Raw SETTING_FRAME0 value for "no coordinate", metres (int24 0x800260 / 1000), and a tolerance.
_INVALID_SETTING_M = -8388.0
_ANCHORS_PER_GROUP = 10


@dataclass(frozen=True, slots=True)
class FrameRanges:
    """The ranges one frame carries.

    Attributes
    ----------
    tag_ids : (K,) int64
        Tags the frame has ranges for.
    ranges : (K, M) float64, m
        Tag k to anchor m (anchors in id order), NaN where the frame has no distance.
    local_time_ms : int or None
        The frame's local clock, milliseconds.
    dropped : int
        Distances to anchors the table does not have.
    peers : tuple of (tag id, other tag id, range m)
        Inter-UAV ranges reported by the frame's node.
    """

    tag_ids: IntArray
    ranges: FloatArray
    local_time_ms: int | None
    dropped: int = 0
    peers: tuple[tuple[int, int, float], ...] = ()


def _positional(slots: npt.ArrayLike, n_anchors: int) -> tuple[FloatArray, int]:
    """(K, 8) distances in m by slot -> (K, M) with NaN for 0 and for slots past the table."""
    dis = np.asarray(slots, dtype=np.float64)
    if dis.ndim == 1:
        dis = dis[None, :]
    out = np.full((dis.shape[0], n_anchors), np.nan)
    width = min(n_anchors, dis.shape[1])
    out[:, :width] = dis[:, :width]
    dropped = int(np.count_nonzero(dis[:, width:] > 0.0))
    out[~(out > 0.0)] = np.nan
    return out, dropped


def _anchor_frame(frame: AnchorFrame0, n_anchors: int, by_block: bool) -> FrameRanges:
    if by_block:
        dis = frame.positional_distances_cm().astype(np.float64) / 100.0  # (30, 8) cm on the wire
        rows = np.flatnonzero((dis > 0.0).any(axis=1))
        ranges, dropped = _positional(dis[rows], n_anchors)
        return FrameRanges(rows.astype(np.int64), ranges, frame.local_time_ms, dropped)
    seen: set[int] = set()
    tags = []
    repeated = 0
    for block in frame.valid_tags():
        if block.id in seen:
            repeated += sum(d > 0.0 for d in block.dis_m)
            continue
        seen.add(block.id)
        tags.append(block)
    ids = np.array([b.id for b in tags], dtype=np.int64)
    ranges, dropped = _positional([b.dis_m for b in tags] if tags else np.zeros((0, 8)), n_anchors)
    return FrameRanges(ids, ranges, frame.local_time_ms, dropped + repeated)


def frame_ranges(frame: object, n_anchors: int, by_block: bool = False) -> FrameRanges | None:
    """The ranges of a ranging frame, or None for any other frame (settings, errors, data...).

    Parameters
    ----------
    frame : a decoded frame (AnchorFrame0, TagFrame0, NodeFrame2, NodeFrame3; others give None)
    n_anchors : int
        M, the number of anchors in the table.
    by_block : bool
        ANCHOR_FRAME0 only: number the tags by block position instead of by id byte (see the module notes).
    """
    if n_anchors < 1:
        raise ConfigError(f"frame_ranges needs at least one anchor; got n_anchors={n_anchors}")
    if isinstance(frame, AnchorFrame0):
        return _anchor_frame(frame, n_anchors, by_block)
    if isinstance(frame, TagFrame0):
        ranges, dropped = _positional(frame.dis_m, n_anchors)
        return FrameRanges(np.array([frame.id], dtype=np.int64), ranges, frame.local_time_ms, dropped)
    if isinstance(frame, NodeFrame2 | NodeFrame3):
        row = np.full((1, n_anchors), np.nan)
        dropped = 0
        peers = []
        for node in frame.nodes:
            if not node.dis_m > 0.0:
                continue
            if node.role == Role.TAG:
                peers.append((frame.id, node.id, node.dis_m))
            elif 0 <= node.id < n_anchors:
                row[0, node.id] = node.dis_m
            else:
                dropped += 1
        ids = np.array([frame.id], dtype=np.int64)
        return FrameRanges(ids, row, frame.local_time_ms, dropped, tuple(peers))
    return None


def anchors_from_setting(frame: SettingFrame0) -> tuple[IntArray, FloatArray]:
    """Anchor numbers and positions a SETTING_FRAME0 reports (invalid coordinates left out).

    Returns
    -------
    ids : (A,) int64
        LinkTrack anchor numbers ``10 * anchor_group_index + i``.
    positions : (A, 3) float64, m
    """
    ids: list[int] = []
    rows: list[tuple[float, ...]] = []
    for i, xyz in enumerate(frame.anchors_m):
        if any(abs(c - _INVALID_SETTING_M) < 0.5 for c in xyz):
            continue
        ids.append(_ANCHORS_PER_GROUP * frame.anchor_group_index + i)
        rows.append(tuple(xyz))
    return np.array(ids, dtype=np.int64), np.array(rows, dtype=np.float64).reshape(-1, 3)
