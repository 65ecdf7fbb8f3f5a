"""Frames to ranges, in one place: the range contract's columns from any run of decoded NLink frames.

:func:`ranges_from_frames` is the only code in uwbswarm that decides which tag, which anchor and which time a
distance on the wire belongs to. Every producer calls it: the bulk decoder
(:func:`uwbswarm.protocol.bulk.decode_ranges`), ``uwbswarm decode``
(:func:`uwbswarm.io.capture.decode_capture`), the recorder's live summary and the live pipeline
(:mod:`uwbswarm.live.ranges` turns its rows into a tag x anchor matrix). Its input is :class:`RangingFrames`,
the ranging fields of frames in columns, which the bulk decoder fills straight from the bytes and
:meth:`RangingFrames.from_frames` from frame objects.

The output follows the range contract: anchor ranges with ``t``, ``tag_id``, ``anchor_id``, ``range_m``,
``fp_rssi_db``, ``rx_rssi_db`` and the provenance ``frame_index``, ``frame_type``, ``offset``; inter-node
ranges the same with ``node_a``, ``node_b``. Ids follow the dataset tables (1-based) where the frame numbers
by position, and the modules' own ids where the frame names nodes:

===============================  =========================  ========================  ====================
frame                            tag_id (inter: node_a)     anchor_id (inter: node_b)  rssi
===============================  =========================  ========================  ====================
ANCHOR_FRAME0, positional view   block index k + 1          slot j + 1 (A_j)           no
ANCHOR_FRAME0, vendor view       block id byte; 0xFF        slot j + 1                 no
                                 blocks are left out
TAG_FRAME0                       the frame's id             slot j + 1                 no
NODE_FRAME2/3, AOA_NODE_FRAME0   the frame's id             block id; a block whose    yes
                                 (the outputting node)      role is TAG is an
                                                            inter-node range
NODE_FRAME5 (DR_MODE1)           the frame's id (u32)       block id (u32); never      yes
                                                            inter-node: the role byte
                                                            holds a node number here
NODE_FRAME4                      the tag block's tag_id     the anchor entry's id      no
===============================  =========================  ========================  ====================

So one LinkTrack anchor A_j is ``anchor_id`` j + 1 in ANCHOR_FRAME0 and TAG_FRAME0 rows (the slot numbering
of the tables) and its module id j in NODE frame rows. Which view fits which capture (positional for the
Zhang 2025 hex captures, vendor for a device's raw bytes) is told in :mod:`uwbswarm.protocol.view`.

Distances: a wire 0 in the fixed slots of ANCHOR_FRAME0 and TAG_FRAME0 means "no distance" and gives no row;
every block of a NODE frame gives a row, whatever its distance (the frame lists only the nodes it heard).
Frames without ranges (settings, positions, data transfer, errors) give no rows but keep their place in
``frame_index``.

Time: ``t`` is the frame's ``local_time`` in seconds. Every ranging frame carries that clock (the module's
own millisecond counter, monotonic while it runs), which makes ``t`` a property of the bytes: a capture
decodes to the same table live, in a recording and in bulk. (``system_time``, the network's shared clock, is
0 on modules that are not synchronised.) A frame given without a clock
(``local_time_ms`` < 0 in :class:`RangingFrames`) falls back to its arrival time when known, else to its
``frame_index``. ``frame_index`` stays in every row, so rows of frames that repeat a clock value (the Zhang
2025 per-point frames were assembled, some with copied trailers) remain distinguishable.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from uwbswarm.errors import FrameError
from uwbswarm.protocol.frames import Frame
from uwbswarm.protocol.linktrack import ANCHOR_BLOCKS, INVALID_ID, AnchorFrame0, TagFrame0
from uwbswarm.protocol.node import NodeFrame2, NodeFrame3
from uwbswarm.protocol.node_ext import AoaNodeFrame0, NodeFrame4, NodeFrame5
from uwbswarm.protocol.view import View
from uwbswarm.protocol.wire import FrameType, Role

__all__ = [
    "RANGING_FRAMES",
    "AnchorRanges",
    "InterRanges",
    "Ranges",
    "RangingFrames",
    "View",
    "ranges_from_frames",
]

I64 = npt.NDArray[np.int64]
F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
U16 = npt.NDArray[np.uint16]
#: Rows before the per-frame columns: (frame row, id a, id b, range m, fp rssi dB, rx rssi dB).
_Part = tuple[I64, I64, I64, F64, F64, F64]

_SLOTS = 8  # distances per ANCHOR_FRAME0 block and per TAG_FRAME0: anchors A0..A7
_NODE_RSSI = (NodeFrame2, NodeFrame3, NodeFrame5, AoaNodeFrame0)
_RSSI_CODES = frozenset(int(c.FRAME_TYPE) for c in _NODE_RSSI)
# Columns of RangingFrames that must have one length: per frame, per ANCHOR_FRAME0, per TAG_FRAME0, per block.
_GROUPS = (
    ("frame_index", "frame_type", "offset", "local_time_ms", "arrival_s"),
    ("anchor_frame", "anchor_dis_cm", "anchor_block_id"),
    ("tag_frame", "tag_id", "tag_dis_m"),
    (
        "block_frame",
        "block_own_id",
        "block_role",
        "block_id",
        "block_dis_m",
        "block_fp_rssi_db",
        "block_rx_rssi_db",
    ),
)
#: The frame classes that carry ranges (every other frame gives no rows).
RANGING_FRAMES = (AnchorFrame0, TagFrame0, NodeFrame4, *_NODE_RSSI)


def _empty(dtype: type, *shape: int) -> npt.NDArray[Any]:
    out: npt.NDArray[Any] = np.zeros((0, *shape), dtype=dtype)
    out.flags.writeable = False
    return out


_EMPTY: dict[str, npt.NDArray[Any]] = {
    "anchor_frame": _empty(np.int64),
    "anchor_dis_cm": _empty(np.uint16, ANCHOR_BLOCKS, _SLOTS),
    "anchor_block_id": _empty(np.uint8, ANCHOR_BLOCKS),
    "tag_frame": _empty(np.int64),
    "tag_id": _empty(np.int64),
    "tag_dis_m": _empty(np.float64, _SLOTS),
    **{name: _empty(np.int64) for name in ("block_frame", "block_own_id", "block_role", "block_id")},
    **{name: _empty(np.float64) for name in ("block_dis_m", "block_fp_rssi_db", "block_rx_rssi_db")},
}


@dataclass(frozen=True, slots=True, eq=False)
class RangingFrames:
    """The ranging fields of n frames, in columns: what :func:`ranges_from_frames` reads.

    Attributes
    ----------
    frame_index : (n,) int64
        Position of each frame in its stream or capture (provenance; counts frames without ranges too).
    frame_type : (n,) int64
        :class:`~uwbswarm.protocol.wire.FrameType` value of each frame.
    offset : (n,) int64
        Byte offset of each frame in its capture, -1 when unknown.
    local_time_ms : (n,) int64
        The frame's local clock, milliseconds; -1 for a frame without one.
    arrival_s : (n,) float64, s
        When the frame's last byte arrived, NaN when unknown (only used for frames without a clock).
    anchor_frame : (P,) int64
        For each ANCHOR_FRAME0, its row among the n frames.
    anchor_dis_cm : (P, 30, 8) uint16, cm
        dis0..dis7 of blocks 0..29 (0 = no distance).
    anchor_block_id : (P, 30) uint8
        The blocks' id bytes (0xFF = invalid block).
    tag_frame : (Q,) int64
        For each TAG_FRAME0, its row among the n frames.
    tag_id : (Q,) int64
        The TAG_FRAME0's id.
    tag_dis_m : (Q, 8) float64, m
        dis0..dis7 (0 = no distance).
    block_frame : (B,) int64
        For each NODE block (or NODE_FRAME4 anchor entry), its frame's row among the n frames.
    block_own_id : (B,) int64
        The node the distance is measured from: the frame's id, or the NODE_FRAME4 tag block's id.
    block_role, block_id : (B,) int64
        The other node: its role byte (ANCHOR for NODE_FRAME4 entries) and id.
    block_dis_m : (B,) float64, m
    block_fp_rssi_db, block_rx_rssi_db : (B,) float64, dB
        NaN where the frame type carries no signal levels.
    """

    frame_index: I64
    frame_type: I64
    offset: I64
    local_time_ms: I64
    arrival_s: F64
    anchor_frame: I64
    anchor_dis_cm: U16
    anchor_block_id: U8
    tag_frame: I64
    tag_id: I64
    tag_dis_m: F64
    block_frame: I64
    block_own_id: I64
    block_role: I64
    block_id: I64
    block_dis_m: F64
    block_fp_rssi_db: F64
    block_rx_rssi_db: F64

    def __post_init__(self) -> None:
        n = self.frame_index.shape[0]
        for names in _GROUPS:
            sizes = {name: len(getattr(self, name)) for name in names}
            if len(set(sizes.values())) > 1:
                raise FrameError(f"RangingFrames: columns of one group differ in length: {sizes}")
        for name in ("anchor_frame", "tag_frame", "block_frame"):
            rows = getattr(self, name)
            if rows.size and not 0 <= int(rows.min()) <= int(rows.max()) < n:
                raise FrameError(f"RangingFrames: {name} points outside the {n} frames")

    def __len__(self) -> int:
        return int(self.frame_index.shape[0])

    @classmethod
    def from_frames(
        cls,
        frames: Sequence[Frame | object],
        offsets: Sequence[int] | None = None,
        arrival_s: Sequence[float] | None = None,
        first_index: int = 0,
    ) -> RangingFrames:
        """The ranging fields of decoded frame objects (frames without ranges are skipped but counted).

        Parameters
        ----------
        frames : sequence of Frame
            In stream order, as :class:`~uwbswarm.protocol.stream.StreamDecoder` returns them.
        offsets : sequence of int, optional
            Byte offset of each frame (``feed_with_offsets``); default -1.
        arrival_s : sequence of float, optional
            Arrival time of each frame, seconds; default unknown.
        first_index : int
            ``frame_index`` of ``frames[0]`` (a stream decoded piece by piece keeps counting).
        """
        if offsets is not None and len(offsets) != len(frames):
            raise FrameError(f"RangingFrames.from_frames: {len(offsets)} offsets for {len(frames)} frames")
        if arrival_s is not None and len(arrival_s) != len(frames):
            raise FrameError(
                f"RangingFrames.from_frames: {len(arrival_s)} arrival times for {len(frames)} frames"
            )
        head: list[tuple[int, int, int, int, float]] = []
        anchor_rows: list[int] = []
        anchor_dis: list[tuple[float, ...]] = []
        anchor_ids: list[int] = []
        tag_rows: list[int] = []
        tag_ids: list[int] = []
        tag_dis: list[tuple[float, ...]] = []
        blocks: list[tuple[int, int, int, int, float, float, float]] = []
        nan = float("nan")
        for i, f in enumerate(frames):
            if isinstance(f, AnchorFrame0):
                anchor_rows.append(len(head))
                anchor_dis.extend(b.dis_m for b in f.blocks)
                anchor_ids.extend(b.id for b in f.blocks)
            elif isinstance(f, TagFrame0):
                tag_rows.append(len(head))
                tag_ids.append(f.id)
                tag_dis.append(f.dis_m)
            elif isinstance(f, _NODE_RSSI):
                row = len(head)
                blocks += [(row, f.id, n.role, n.id, n.dis_m, n.fp_rssi_db, n.rx_rssi_db) for n in f.nodes]
            elif isinstance(f, NodeFrame4):
                row = len(head)
                blocks += [
                    (row, t.tag_id, Role.ANCHOR, a.id, a.dis_m, nan, nan) for t in f.tags for a in t.anchors
                ]
            else:
                continue
            head.append(
                (
                    first_index + i,
                    int(f.FRAME_TYPE),
                    -1 if offsets is None else int(offsets[i]),
                    int(f.local_time_ms),
                    nan if arrival_s is None else float(arrival_s[i]),
                )
            )
        if len(anchor_ids) != len(anchor_rows) * ANCHOR_BLOCKS:
            raise FrameError(f"RangingFrames.from_frames: an ANCHOR_FRAME0 has not {ANCHOR_BLOCKS} blocks")
        # ids and counters are exact in float64 (u32 ids, u32 ms clocks, int frame counts)
        h = np.array(head, dtype=np.float64).reshape(-1, 5)
        columns: dict[str, Any] = {
            "frame_index": h[:, 0].astype(np.int64),
            "frame_type": h[:, 1].astype(np.int64),
            "offset": h[:, 2].astype(np.int64),
            "local_time_ms": h[:, 3].astype(np.int64),
            "arrival_s": h[:, 4].copy(),
        }
        if anchor_rows:
            dis = np.array(anchor_dis, dtype=np.float64).reshape(-1, ANCHOR_BLOCKS, _SLOTS)
            columns["anchor_frame"] = np.array(anchor_rows, dtype=np.int64)
            columns["anchor_dis_cm"] = np.rint(dis * 100.0).astype(np.uint16)
            columns["anchor_block_id"] = np.array(anchor_ids, dtype=np.uint8).reshape(-1, ANCHOR_BLOCKS)
        if tag_rows:
            columns["tag_frame"] = np.array(tag_rows, dtype=np.int64)
            columns["tag_id"] = np.array(tag_ids, dtype=np.int64)
            columns["tag_dis_m"] = np.array(tag_dis, dtype=np.float64).reshape(-1, _SLOTS)
        if blocks:
            b = np.array(blocks, dtype=np.float64)
            for i, name in enumerate(("block_frame", "block_own_id", "block_role", "block_id")):
                columns[name] = b[:, i].astype(np.int64)
            for i, name in enumerate(("block_dis_m", "block_fp_rssi_db", "block_rx_rssi_db"), start=4):
                columns[name] = b[:, i].copy()
        # Empty groups share read-only empty arrays (most runs of frames hold one kind of frame).
        return cls(**{**_EMPTY, **columns})


@dataclass(frozen=True, slots=True, eq=False)
class AnchorRanges:
    """Anchor ranges in the range contract's columns, R rows in frame order.

    Attributes
    ----------
    t : (R,) float64, s
    tag_id, anchor_id : (R,) int64
    range_m : (R,) float64, m
    fp_rssi_db, rx_rssi_db : (R,) float64, dB (NaN where the frame carries none)
    frame_index, frame_type, offset : (R,) int64
        Provenance: the frame's position in its stream, its FrameType value, its byte offset (-1 unknown).
    """

    t: F64
    tag_id: I64
    anchor_id: I64
    range_m: F64
    fp_rssi_db: F64
    rx_rssi_db: F64
    frame_index: I64
    frame_type: I64
    offset: I64

    def __len__(self) -> int:
        return int(self.t.shape[0])


@dataclass(frozen=True, slots=True, eq=False)
class InterRanges:
    """Inter-node ranges (tag-tag) in the range contract's columns, I rows in frame order.

    Attributes
    ----------
    t : (I,) float64, s
    node_a, node_b : (I,) int64
        The node that reported the range and the node it ranged to.
    range_m : (I,) float64, m
    fp_rssi_db, rx_rssi_db : (I,) float64, dB
    frame_index, frame_type, offset : (I,) int64
        Provenance, as in :class:`AnchorRanges`.
    """

    t: F64
    node_a: I64
    node_b: I64
    range_m: F64
    fp_rssi_db: F64
    rx_rssi_db: F64
    frame_index: I64
    frame_type: I64
    offset: I64

    def __len__(self) -> int:
        return int(self.t.shape[0])


@dataclass(frozen=True, slots=True, eq=False)
class Ranges:
    """What :func:`ranges_from_frames` returns.

    Attributes
    ----------
    anchor : AnchorRanges
    inter : InterRanges
    rssi : bool
        Some frame carried signal levels (NODE_FRAME2/3/5, AOA_NODE_FRAME0), so the rssi columns mean
        something; without any they are all NaN and a table leaves them out.
    view : View
        The ANCHOR_FRAME0 view the rows were made with.
    """

    anchor: AnchorRanges
    inter: InterRanges
    rssi: bool
    view: View


def _frame_times(frames: RangingFrames) -> F64:
    """``t`` of each frame: local_time in s; else the arrival time; else the frame index (module notes)."""
    t: F64 = frames.local_time_ms / 1000.0
    none = frames.local_time_ms < 0
    if none.any():
        fallback = np.where(np.isfinite(frames.arrival_s), frames.arrival_s, frames.frame_index)
        t[none] = fallback[none]
    return t


def _rows(frames: RangingFrames, view: View) -> tuple[list[_Part], list[_Part]]:
    """The parts of the anchor and of the inter-node rows, each part in frame order."""
    anchor: list[_Part] = []
    inter: list[_Part] = []
    if frames.anchor_frame.size:
        dis = frames.anchor_dis_cm
        used = dis != 0
        if view is View.VENDOR:
            used &= (frames.anchor_block_id != INVALID_ID)[:, :, None]
        p, k, j = np.nonzero(used)
        if view is View.VENDOR:
            tag = frames.anchor_block_id[p, k].astype(np.int64)
        else:
            tag = k + 1
        none = np.full(p.size, np.nan)
        anchor.append((frames.anchor_frame[p], tag, j + 1, dis[p, k, j] / 100.0, none, none))
    if frames.tag_frame.size:
        q, j = np.nonzero(frames.tag_dis_m != 0.0)
        none = np.full(q.size, np.nan)
        anchor.append((frames.tag_frame[q], frames.tag_id[q], j + 1, frames.tag_dis_m[q, j], none, none))
    if frames.block_frame.size:
        ftype = frames.frame_type[frames.block_frame]
        peer = (frames.block_role == Role.TAG) & (ftype != FrameType.NODE_FRAME5)
        anchor.append(_blocks(frames, ~peer))
        if peer.any():
            inter.append(_blocks(frames, peer))
    return anchor, inter


def _blocks(frames: RangingFrames, keep: npt.NDArray[np.bool_]) -> _Part:
    return (
        frames.block_frame[keep],
        frames.block_own_id[keep],
        frames.block_id[keep],
        frames.block_dis_m[keep],
        frames.block_fp_rssi_db[keep],
        frames.block_rx_rssi_db[keep],
    )


def _join(
    frames: RangingFrames, t: F64, parts: list[_Part]
) -> tuple[F64, I64, I64, F64, F64, F64, I64, I64, I64]:
    """Concatenate parts, order rows by frame (stable), and add the per-frame columns."""
    if not parts:
        z = np.zeros(0, dtype=np.int64)
        e = np.zeros(0, dtype=np.float64)
        return e, z, z, e, e, e, z, z, z
    row, a, b, r, fp, rx = parts[0]
    if len(parts) > 1:
        # Frames of different kinds interleave: merge the parts back into frame order.
        row = np.concatenate([p[0] for p in parts])
        order = np.argsort(row, kind="stable")
        row = row[order]
        a, b = (np.concatenate([p[i] for p in parts])[order] for i in (1, 2))
        r, fp, rx = (np.concatenate([p[i] for p in parts])[order] for i in (3, 4, 5))
    return (
        t[row],
        a.astype(np.int64, copy=False),
        b.astype(np.int64, copy=False),
        r.astype(np.float64, copy=False),
        fp,
        rx,
        frames.frame_index[row],
        frames.frame_type[row],
        frames.offset[row],
    )


def ranges_from_frames(frames: RangingFrames | Sequence[Frame | object], view: View | str) -> Ranges:
    """The range contract's rows of a run of frames (see the module notes for ids, distances and times).

    Parameters
    ----------
    frames : RangingFrames, or a sequence of decoded frames
        A sequence is read with :meth:`RangingFrames.from_frames` (no offsets, no arrival times).
    view : View or str
        ``"positional"`` or ``"vendor"``: how ANCHOR_FRAME0 blocks map to tags
        (:mod:`~uwbswarm.protocol.view`; :func:`~uwbswarm.protocol.view.default_view` gives the one that fits
        a capture).

    Returns
    -------
    Ranges
        Anchor ranges and inter-node ranges, each in frame order (and block, then anchor order within a
        frame).

    Raises
    ------
    ConfigError
        ``view`` is not a view word.
    """
    view = View.parse(view)
    rf = frames if isinstance(frames, RangingFrames) else RangingFrames.from_frames(frames)
    t = _frame_times(rf)
    anchor_parts, inter_parts = _rows(rf, view)
    return Ranges(
        anchor=AnchorRanges(*_join(rf, t, anchor_parts)),
        inter=InterRanges(*_join(rf, t, inter_parts)),
        rssi=not _RSSI_CODES.isdisjoint(np.unique(rf.frame_type).tolist()),
        view=view,
    )
