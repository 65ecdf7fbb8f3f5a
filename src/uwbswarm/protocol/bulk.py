"""Bulk decoding of a whole capture into numpy arrays, for ANCHOR_FRAME0, NODE_FRAME2 and NODE_FRAME3.

The stream decoder walks frames one by one in Python; here the same greedy walk (a frame is the first
verified candidate at or after the end of the previous one) is done with numpy passes:

- ANCHOR_FRAME0: back-to-back frames are checked at the 896-byte stride (header pair and 0xEE tail of
  thousands of frames per numpy call) and only the gaps between such runs are scanned byte by byte; an
  unbroken run is then read in place through a structured dtype with a strided view (no copy), and the
  int24 positions through overlapping int32 fields, shifted left and back right to sign-extend bit 23.
- NODE_FRAME2/3: every header pair is a candidate; the length field must equal fixed part + node count x
  block size + 1, and the sum check comes from a running byte sum taken modulo 256
  (``sum(a[p:q]) & 0xFF == (S[q] - S[p]) & 0xFF`` with ``S`` the uint8 cumulative sum); overlaps are resolved
  by a Python loop only when two verified candidates overlap; heads and blocks are cut out through a strided
  window view (one row per frame) and read through structured dtypes.

Each decoder considers one frame type; in a capture that mixes types, a frame of another type is simply
not matched. :func:`ranging_frames` hands the ranging fields of a capture to
:func:`~uwbswarm.protocol.ranges.ranges_from_frames` (the one place where frames become ranges), and
:func:`decode_ranges` does both.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from uwbswarm.protocol.ranges import Ranges, RangingFrames, ranges_from_frames
from uwbswarm.protocol.view import View
from uwbswarm.protocol.wire import ANCHOR_TAIL, SPECS, FrameType

__all__ = [
    "ANCHOR_DTYPE",
    "AnchorFrame0Array",
    "NodeFrame2Array",
    "NodeFrame3Array",
    "as_uint8",
    "decode_anchor_frames",
    "decode_node_frame2",
    "decode_node_frame3",
    "decode_ranges",
    "ranging_frames",
]

U8 = npt.NDArray[np.uint8]
I64 = npt.NDArray[np.int64]
F64 = npt.NDArray[np.float64]

_BLOCK_DTYPE = np.dtype([("id", "u1"), ("role", "u1"), ("pos", "u1", (9,)), ("dis", "<u2", (8,))])
#: Structured dtype of one 896-byte ANCHOR_FRAME0.
ANCHOR_DTYPE = np.dtype(
    [
        ("header", "u1", (2,)),
        ("blocks", _BLOCK_DTYPE, (30,)),
        ("reserved0", "u1", (67,)),
        ("local_time", "<u4"),
        ("reserved1", "u1", (4,)),
        ("voltage", "<u2"),
        ("system_time", "<u4"),
        ("node_id", "u1"),
        ("node_role", "u1"),
        ("tail", "u1"),
    ]
)
_NF3_HEAD = np.dtype(
    [
        ("head", "u1", (4,)),
        ("role", "u1"),
        ("id", "u1"),
        ("local_time", "<u4"),
        ("system_time", "<u4"),
        ("reserved", "u1", (4,)),
        ("voltage", "<u2"),
        ("count", "u1"),
    ]
)
_NF2_HEAD = np.dtype(
    [
        ("head", "u1", (4,)),
        ("role", "u1"),
        ("id", "u1"),
        ("system_time", "<u4"),
        ("eop", "u1", (3,)),
        ("pos", "u1", (9,)),
        ("vel", "u1", (9,)),
        ("reserved0", "u1", (9,)),
        ("gyro", "<f4", (3,)),
        ("acc", "<f4", (3,)),
        ("reserved1", "u1", (12,)),
        ("angle", "<i2", (3,)),
        ("quaternion", "<f4", (4,)),
        ("reserved2", "u1", (4,)),
        ("local_time", "<u4"),
        ("reserved3", "u1", (10,)),
        ("voltage", "<u2"),
        ("count", "u1"),
    ]
)
_RANGE_BLOCK = np.dtype([("role", "u1"), ("id", "u1"), ("dis", "u1", (3,)), ("fp", "u1"), ("rx", "u1")])
_NF2_BLOCK = np.dtype([*_RANGE_BLOCK.descr, ("reserved", "u1", (6,))])
assert ANCHOR_DTYPE.itemsize == 896 and _NF3_HEAD.itemsize == 21 and _NF2_HEAD.itemsize == 119


def as_uint8(data: bytes | bytearray | memoryview | npt.NDArray[np.generic]) -> U8:
    """A flat uint8 view of a capture (no copy for bytes, bytearray, memoryview or a uint8 array)."""
    if isinstance(data, np.ndarray):
        arr: U8 = np.ascontiguousarray(data).reshape(-1).view(np.uint8)
        return arr
    return np.frombuffer(data, dtype=np.uint8)


def int24(raw: U8) -> npt.NDArray[np.int32]:
    """Little-endian int24 from the last axis of size 3 (shape (..., 3) -> (...))."""
    v = raw[..., 0].astype(np.int32) | raw[..., 1].astype(np.int32) << 8 | raw[..., 2].astype(np.int32) << 16
    # Sign extension from bit 23.
    out: npt.NDArray[np.int32] = (v ^ 0x800000) - 0x800000
    return out


def _windows(a: U8, starts: I64, size: int) -> U8:
    """Rows ``a[s : s + size]`` for each start (copied), as an (n, size) array; every row must fit."""
    if starts.size == 0:
        return np.zeros((0, size), dtype=np.uint8)
    view = np.lib.stride_tricks.as_strided(
        a, shape=(a.size - size + 1, size), strides=(1, 1), writeable=False
    )
    rows: U8 = view[starts]
    return rows


def _non_overlapping(starts: I64, lengths: I64) -> I64:
    """Indices of the candidates kept by a greedy left-to-right walk that skips overlapping ones."""
    if starts.size < 2 or bool(np.all(starts[1:] >= starts[:-1] + lengths[:-1])):
        every: I64 = np.arange(starts.size, dtype=np.int64)
        return every
    keep = []
    end = -1
    for i, (s, n) in enumerate(zip(starts.tolist(), lengths.tolist(), strict=True)):
        if s >= end:
            keep.append(i)
            end = s + n
    kept: I64 = np.asarray(keep, dtype=np.int64)
    return kept


def _pair_candidates(a: U8, ftype: FrameType, min_size: int) -> I64:
    """Offsets of the header pair of ``ftype`` that leave at least ``min_size`` bytes."""
    if a.size < min_size:
        return np.zeros(0, dtype=np.int64)
    idx = np.flatnonzero(a[: a.size - min_size + 1] == ftype.value >> 8)
    hits: I64 = idx[a[idx + 1] == (ftype.value & 0xFF)].astype(np.int64)
    return hits


@dataclass(frozen=True, slots=True, eq=False)
class AnchorFrame0Array:
    """Every ANCHOR_FRAME0 of a capture as arrays (n frames, 30 blocks, 8 anchors).

    Attributes
    ----------
    offsets : (n,) int64
        Byte offset of each frame's header in the capture.
    dis_cm : (n, 30, 8) uint16
        Raw distances, centimetres (block k is tag_id k + 1 in the positional view; 0 = no distance).
    block_id, block_role : (n, 30) uint8
        Id (0xFF = invalid) and role bytes of each block.
    pos_mm : (n, 30, 3) int32
        Raw tag positions, millimetres (see :attr:`pos_m`).
    local_time_ms, system_time_ms : (n,) int64
        Node clocks, milliseconds.
    voltage_v : (n,) float64
        Supply voltage, volts.
    node_id, node_role : (n,) uint8
        The outputting node.
    """

    offsets: I64
    dis_cm: npt.NDArray[np.uint16]
    block_id: U8
    block_role: U8
    pos_mm: npt.NDArray[np.int32]
    local_time_ms: I64
    system_time_ms: I64
    voltage_v: F64
    node_id: U8
    node_role: U8

    def __len__(self) -> int:
        return int(self.offsets.size)

    @property
    def pos_m(self) -> F64:
        """Tag positions (n, 30, 3), metres."""
        out: F64 = self.pos_mm / 1000.0
        return out

    @property
    def dis_m(self) -> F64:
        """Distances (n, 30, 8) in metres with NaN where the wire holds 0 (no distance)."""
        d = self.dis_cm.astype(np.float64) / 100.0
        d[self.dis_cm == 0] = np.nan
        return d


def decode_anchor_frames(data: bytes | bytearray | memoryview | npt.NDArray[np.generic]) -> AnchorFrame0Array:
    """Decode every ANCHOR_FRAME0 of a capture (misaligned start, garbage and torn frames allowed).

    Parameters
    ----------
    data : bytes-like or uint8 array (N,)
        The raw capture.

    Returns
    -------
    AnchorFrame0Array
        Frames in capture order; a candidate is kept when its tail is 0xEE and it does not start inside an
        earlier kept frame (the same rule as :class:`~uwbswarm.protocol.stream.StreamDecoder`).
    """
    a = as_uint8(data)
    idx, runs = _anchor_runs(a)
    size = ANCHOR_DTYPE.itemsize
    if len(runs) == 1:  # the usual case, one unbroken run: read the fields in place, no copy
        buf, base, n = a, runs[0][0], runs[0][1]
    elif runs:
        buf, base, n = _windows(a, idx, size).reshape(-1), 0, idx.size
    else:
        buf, base, n = np.zeros(size, dtype=np.uint8), 0, 0
    rec = np.ndarray((n,), dtype=ANCHOR_DTYPE, buffer=buf, offset=base, strides=(size,))
    blocks = rec["blocks"]
    # int24 positions: read 4 bytes as int32 (overlapping fields), then shift the extra byte out with sign.
    pos32 = np.ndarray((n, 30), dtype=_POS32_DTYPE, buffer=buf, offset=base + 2, strides=(size, 27))
    pos_mm = np.empty((n, 30, 3), dtype=np.int32)
    for j, name in enumerate(("x", "y", "z")):
        np.right_shift(np.left_shift(pos32[name], 8), 8, out=pos_mm[:, :, j])
    return AnchorFrame0Array(
        offsets=idx,
        dis_cm=np.ascontiguousarray(blocks["dis"]),
        block_id=np.ascontiguousarray(blocks["id"]),
        block_role=np.ascontiguousarray(blocks["role"]),
        pos_mm=pos_mm,
        local_time_ms=rec["local_time"].astype(np.int64),
        system_time_ms=rec["system_time"].astype(np.int64),
        voltage_v=rec["voltage"] / 1000.0,
        node_id=rec["node_id"].copy(),
        node_role=rec["node_role"].copy(),
    )


_POS32_DTYPE = np.dtype(
    {"names": ["x", "y", "z"], "formats": ["<i4"] * 3, "offsets": [2, 5, 8], "itemsize": 27}
)
_RUN_CHUNK = 4096  # frames checked per step when extending a run
_SCAN_WINDOW = 1 << 16  # bytes scanned per step when looking for the next frame


def _first_anchor(a: U8, pos: int) -> int:
    """Offset of the first verified ANCHOR_FRAME0 candidate at or after ``pos``, or -1."""
    size = ANCHOR_DTYPE.itemsize
    window = _SCAN_WINDOW
    while pos <= a.size - size:
        stop = min(a.size - size + 1, pos + window)
        c = np.flatnonzero(a[pos:stop] == 0x55) + pos
        c = c[a[c + 1] == 0]
        c = c[a[c + size - 1] == ANCHOR_TAIL]
        if c.size:
            return int(c[0])
        pos = stop
        window *= 2
    return -1


def _anchor_runs(a: U8) -> tuple[I64, list[tuple[int, int]]]:
    """Offsets of the frames a greedy left-to-right walk accepts, and the (start, count) runs of them.

    After a frame at p is accepted the next accepted one is the first verified candidate at or after p + 896;
    when p + 896 itself verifies that is it, so runs of back-to-back frames are checked at the frame stride
    (cost per frame, not per byte) and only the gaps between runs are scanned byte by byte.
    """
    size = ANCHOR_DTYPE.itemsize
    parts: list[I64] = []
    runs: list[tuple[int, int]] = []
    p = _first_anchor(a, 0)
    while p >= 0:
        start = p
        while True:
            k = min((a.size - p) // size, _RUN_CHUNK)
            idx = p + size * np.arange(k, dtype=np.int64)
            ok = (a[idx] == 0x55) & (a[idx + 1] == 0) & (a[idx + size - 1] == ANCHOR_TAIL)
            bad = np.flatnonzero(~ok)
            r = int(bad[0]) if bad.size else k
            parts.append(idx[:r])
            p += size * r
            if r < k or k == 0:
                break
        runs.append((start, (p - start) // size))
        p = _first_anchor(a, p)
    offsets: I64 = np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)
    return offsets, runs


@dataclass(frozen=True, slots=True, eq=False)
class NodeFrame3Array:
    """Every NODE_FRAME3 of a capture: per-frame head arrays (n,) and flat per-block arrays (B,).

    Attributes
    ----------
    offsets : (n,) int64
        Byte offset of each frame.
    role, id : (n,) uint8
        The outputting node (a tag in LP modes).
    local_time_ms, system_time_ms : (n,) int64
        Node clocks, milliseconds.
    voltage_v : (n,) float64
        Volts.
    node_count : (n,) int64
        Blocks in each frame.
    block_frame : (B,) int64
        Index (into the n frames) of the frame each block belongs to.
    block_role, block_id : (B,) uint8
        The other node of each block.
    dis_m : (B,) float64
        Distance, metres.
    fp_rssi_db, rx_rssi_db : (B,) float64
        First-path and total received power, dB.
    """

    offsets: I64
    role: U8
    id: U8
    local_time_ms: I64
    system_time_ms: I64
    voltage_v: F64
    node_count: I64
    block_frame: I64
    block_role: U8
    block_id: U8
    dis_m: F64
    fp_rssi_db: F64
    rx_rssi_db: F64

    def __len__(self) -> int:
        return int(self.offsets.size)


@dataclass(frozen=True, slots=True, eq=False)
class NodeFrame2Array(NodeFrame3Array):
    """Every NODE_FRAME2 of a capture: the NODE_FRAME3 arrays plus the node's own solution and IMU.

    Attributes
    ----------
    pos_m : (n, 3) float64, metres
    vel_mps : (n, 3) float64, m/s
    eop_m : (n, 3) float64, metres
    gyro_radps, acc_mps2 : (n, 3) float64
    angle_rad : (n, 3) float64, radians
    quaternion : (n, 4) float64
    """

    pos_m: F64 = field(default_factory=lambda: np.zeros((0, 3)))
    vel_mps: F64 = field(default_factory=lambda: np.zeros((0, 3)))
    eop_m: F64 = field(default_factory=lambda: np.zeros((0, 3)))
    gyro_radps: F64 = field(default_factory=lambda: np.zeros((0, 3)))
    acc_mps2: F64 = field(default_factory=lambda: np.zeros((0, 3)))
    angle_rad: F64 = field(default_factory=lambda: np.zeros((0, 3)))
    quaternion: F64 = field(default_factory=lambda: np.zeros((0, 4)))


def _node_frames(
    a: U8, ftype: FrameType, head: np.dtype[np.void], block: np.dtype[np.void]
) -> tuple[I64, npt.NDArray[np.void], I64, npt.NDArray[np.void]]:
    """Verified non-overlapping frames of a fixed-block NODE type: offsets, heads, block frame, blocks."""
    fixed = head.itemsize
    spec = SPECS[ftype]
    idx = _pair_candidates(a, ftype, spec.min_length)
    length = a[idx + 2].astype(np.int64) | a[idx + 3].astype(np.int64) << 8
    count = a[idx + fixed - 1].astype(np.int64)
    ok = (length == fixed + count * block.itemsize + 1) & (idx + length <= a.size)
    idx, length = idx[ok], length[ok]
    if idx.size:
        # Running sum modulo 256: the uint8 cumulative sum wraps exactly as the check byte does.
        run = np.zeros(a.size + 1, dtype=np.uint8)
        np.cumsum(a, dtype=np.uint8, out=run[1:])
        last = idx + length - 1
        ok = (run[last] - run[idx]).astype(np.uint8) == a[last]
        idx, length = idx[ok], length[ok]
    keep = _non_overlapping(idx, length)
    idx = idx[keep]
    heads = _windows(a, idx, fixed).view(head).reshape(-1)
    count = heads["count"].astype(np.int64)
    frame_of_block = np.repeat(np.arange(idx.size, dtype=np.int64), count)
    first = np.cumsum(count) - count  # index of each frame's first block in the flat block list
    within = np.arange(frame_of_block.size, dtype=np.int64) - np.repeat(first, count)
    starts = idx[frame_of_block] + fixed + within * block.itemsize
    blocks = _windows(a, starts, block.itemsize).view(block).reshape(-1)
    return idx, heads, frame_of_block, blocks


def _node_common(
    idx: I64, heads: npt.NDArray[np.void], frame_of: I64, blocks: npt.NDArray[np.void]
) -> dict[str, object]:
    return {
        "offsets": idx,
        "role": heads["role"].copy(),
        "id": heads["id"].copy(),
        "local_time_ms": heads["local_time"].astype(np.int64),
        "system_time_ms": heads["system_time"].astype(np.int64),
        "voltage_v": heads["voltage"] / 1000.0,
        "node_count": heads["count"].astype(np.int64),
        "block_frame": frame_of,
        "block_role": blocks["role"].copy(),
        "block_id": blocks["id"].copy(),
        "dis_m": int24(blocks["dis"]) / 1000.0,
        "fp_rssi_db": blocks["fp"] / -2.0,
        "rx_rssi_db": blocks["rx"] / -2.0,
    }


def decode_node_frame3(data: bytes | bytearray | memoryview | npt.NDArray[np.generic]) -> NodeFrame3Array:
    """Decode every NODE_FRAME3 of a capture (length, node count and sum verified for each frame)."""
    parts = _node_frames(as_uint8(data), FrameType.NODE_FRAME3, _NF3_HEAD, _RANGE_BLOCK)
    return NodeFrame3Array(**_node_common(*parts))  # type: ignore[arg-type]


def decode_node_frame2(data: bytes | bytearray | memoryview | npt.NDArray[np.generic]) -> NodeFrame2Array:
    """Decode every NODE_FRAME2 of a capture (length, node count and sum verified for each frame)."""
    idx, heads, frame_of, blocks = _node_frames(as_uint8(data), FrameType.NODE_FRAME2, _NF2_HEAD, _NF2_BLOCK)
    return NodeFrame2Array(
        **_node_common(idx, heads, frame_of, blocks),  # type: ignore[arg-type]
        pos_m=int24(heads["pos"].reshape(-1, 3, 3)) / 1000.0,
        vel_mps=int24(heads["vel"].reshape(-1, 3, 3)) / 10000.0,
        eop_m=heads["eop"] / 100.0,
        gyro_radps=heads["gyro"].astype(np.float64),
        acc_mps2=heads["acc"].astype(np.float64),
        angle_rad=heads["angle"] / (100.0 * (180.0 / np.pi)),  # same operation order as NodeFrame2
        quaternion=heads["quaternion"].astype(np.float64),
    )


def ranging_frames(data: bytes | bytearray | memoryview | npt.NDArray[np.generic]) -> RangingFrames:
    """The ranging fields of every ANCHOR_FRAME0, NODE_FRAME2 and NODE_FRAME3 of a capture, in columns.

    ``frame_index`` counts the frames of these three types in capture order (frames of other types are
    not seen by the bulk decoders); ``offset`` is each frame's byte offset.
    """
    a = as_uint8(data)
    anchor = decode_anchor_frames(a)
    nodes = (decode_node_frame2(a), decode_node_frame3(a))
    types = (FrameType.ANCHOR_FRAME0, FrameType.NODE_FRAME2, FrameType.NODE_FRAME3)
    offsets = np.concatenate([anchor.offsets, *(n.offsets for n in nodes)])
    ftype = np.repeat(np.array([int(t) for t in types], dtype=np.int64), [len(anchor), *map(len, nodes)])
    local = np.concatenate([anchor.local_time_ms, *(n.local_time_ms for n in nodes)])
    # Frames of the three types never overlap (each decoder keeps a greedy walk of its own type, and a
    # verified frame of one type inside another's bytes is a coincidence the stream decoder would also
    # skip), so capture order is offset order; one capture normally holds one type and this is a no-op.
    order = np.argsort(offsets, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    block_frame = []
    base = len(anchor)  # the node frames follow the anchor frames in the concatenation above
    for n in nodes:
        block_frame.append(rank[base + n.block_frame])
        base += len(n)
    n_all = offsets.size
    return RangingFrames(
        frame_index=np.arange(n_all, dtype=np.int64),
        frame_type=ftype[order],
        offset=offsets[order],
        local_time_ms=local[order],
        arrival_s=np.full(n_all, np.nan),
        anchor_frame=rank[: len(anchor)],
        anchor_dis_cm=anchor.dis_cm,
        anchor_block_id=anchor.block_id,
        tag_frame=np.zeros(0, dtype=np.int64),
        tag_id=np.zeros(0, dtype=np.int64),
        tag_dis_m=np.zeros((0, 8)),
        block_frame=np.concatenate(block_frame),
        block_own_id=np.concatenate([n.id[n.block_frame] for n in nodes]).astype(np.int64),
        block_role=np.concatenate([n.block_role for n in nodes]).astype(np.int64),
        block_id=np.concatenate([n.block_id for n in nodes]).astype(np.int64),
        block_dis_m=np.concatenate([n.dis_m for n in nodes]),
        block_fp_rssi_db=np.concatenate([n.fp_rssi_db for n in nodes]),
        block_rx_rssi_db=np.concatenate([n.rx_rssi_db for n in nodes]),
    )


def decode_ranges(data: bytes | bytearray | memoryview | npt.NDArray[np.generic], view: View | str) -> Ranges:
    """The range contract's rows of a whole capture, decoded in bulk (ANCHOR_FRAME0, NODE_FRAME2/3).

    :func:`ranging_frames` then :func:`~uwbswarm.protocol.ranges.ranges_from_frames`, which sets the ids,
    the times and the views (see :mod:`uwbswarm.protocol.ranges`).
    """
    return ranges_from_frames(ranging_frames(data), view)
