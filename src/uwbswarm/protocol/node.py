"""Variable-length LinkTrack NODE frames 0 to 3 (``55 02`` .. ``55 05``) and their shared machinery.

Every NODE frame is: header, mark, uint16 total length (bytes 2..3, header and check included), a head,
``valid_node_count`` (u8) and that many node blocks, then a one-byte sum check. Decoding requires the length
to equal exactly fixed part + blocks + 1, which is what every vendor frame shows.

=============  ==================================================================  =====  ==================
frame          head (offset: field)                                                count  block
=============  ==================================================================  =====  ==================
NODE_FRAME0    4 role, 5 id, 6 reserved 4                                          10     role, id, u16 len,
                                                                                          data[len]
NODE_FRAME1    4 role, 5 id, 6 system_time u32, 10 local_time u32, 14 reserved 10,  26     20: role, id, pos
               24 voltage u16 x1000                                                       3 x i24 x1000,
                                                                                          reserved 9
NODE_FRAME2    4 role, 5 id, 6 system_time, 10 eop 3 x u8 x100, 13 pos 3 x i24      118    13: role, id, dis
               x1000, 22 vel 3 x i24 x10000, 31 reserved 9, 40 gyro 3 x f32, 52 acc          i24 x1000, fp
               3 x f32, 64 reserved 12, 76 angle 3 x i16 x100 deg, 82 quaternion            u8 /-2, rx
               4 x f32, 98 reserved 4, 102 local_time, 106 reserved 10, 116 voltage         u8 /-2, reserved 6
NODE_FRAME3    4 role, 5 id, 6 local_time u32, 10 system_time u32, 14 reserved 4,  20     7: role, id, dis
               18 voltage u16 x1000                                                       i24 x1000, fp, rx
=============  ==================================================================  =====  ==================

Times are milliseconds, distances metres, rssi dB (wire: raw = dB x -2), angles radians.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import numpy as np
import numpy.typing as npt

from uwbswarm.errors import FrameError
from uwbswarm.protocol.wire import Field, FrameType, Layout, Role, as_role, frame_bytes, seal_frame

__all__ = [
    "NodeData",
    "NodeFrame0",
    "NodeFrame1",
    "NodeFrame2",
    "NodeFrame3",
    "NodePosition",
    "NodeRange",
]

_DEG = 180.0 / math.pi
B = TypeVar("B")


@dataclass(frozen=True, slots=True)
class NodeData:
    """A data block (NODE_FRAME0 with a one-byte id, NODE_FRAME6 with a four-byte id): who sent what."""

    role: int
    id: int
    data: bytes


@dataclass(frozen=True, slots=True)
class NodePosition:
    """A NODE_FRAME1 block: another node's position (metres), 9 reserved bytes kept."""

    role: int
    id: int
    pos_m: tuple[float, ...]
    reserved: bytes = bytes(9)


@dataclass(frozen=True, slots=True)
class NodeRange:
    """A ranging block (NODE_FRAME2, NODE_FRAME3, NODE_FRAME5): distance to one node and signal levels.

    Attributes
    ----------
    role, id : int
        The other node (an anchor for a tag's frame). In DR_MODE1 the role byte holds a node number.
    dis_m : float
        Distance, metres (wire: int24 mm).
    fp_rssi_db, rx_rssi_db : float
        First-path and total received power, dB (wire: u8 = dB x -2).
    reserved : bytes
        NODE_FRAME2 only: the 6 trailing block bytes (the unpacker reads a u32 system_time there). Empty for
        the other frames.
    """

    role: int
    id: int
    dis_m: float
    fp_rssi_db: float
    rx_rssi_db: float
    reserved: bytes = b""


def head_and_count(
    ftype: FrameType, head: Layout, data: bytes | bytearray | memoryview, offset: int
) -> tuple[bytes, dict[str, Any], int]:
    """Verify the frame at ``offset``, decode its head and read ``valid_node_count`` right after it."""
    frame = frame_bytes(data, offset, ftype)
    values = head.unpack(frame)
    if "role" in values:
        values["role"] = as_role(values["role"])
    return frame, values, frame[head.end]


def length_error(ftype: FrameType, offset: int, length: int, expected: int, count: int) -> FrameError:
    return FrameError(
        f"{ftype.name} at offset {offset}: field 'length' is {length}; expected {expected} for "
        f"valid_node_count {count}"
    )


def fixed_blocks(
    ftype: FrameType,
    frame: bytes,
    offset: int,
    count: int,
    start: int,
    block: Layout,
    make: Callable[..., B],
) -> tuple[B, ...]:
    """Decode ``count`` fixed-size blocks from ``start``; the frame must end right after them."""
    expected = start + count * block.size + 1
    if len(frame) != expected:
        raise length_error(ftype, offset, len(frame), expected, count)
    out = []
    for i in range(count):
        values = block.unpack(frame, start + i * block.size)
        values["role"] = as_role(values["role"])
        out.append(make(**values))
    return tuple(out)


def data_blocks(
    ftype: FrameType, frame: bytes, offset: int, count: int, start: int, id_size: int
) -> tuple[NodeData, ...]:
    """Decode ``count`` blocks of role, id (1 or 4 bytes), u16 data_length, data; checks they fit exactly."""
    pos = start
    end = len(frame) - 1
    out = []
    for i in range(count):
        if pos + 3 + id_size > end:
            raise FrameError(
                f"{ftype.name} at offset {offset}: node block {i} of {count} runs past the frame end"
            )
        role = frame[pos]
        nid = int.from_bytes(frame[pos + 1 : pos + 1 + id_size], "little")
        n = int.from_bytes(frame[pos + 1 + id_size : pos + 3 + id_size], "little")
        pos += 3 + id_size
        if pos + n > end:
            raise FrameError(
                f"{ftype.name} at offset {offset}: node block {i} field 'data_length' is {n}; "
                f"only {end - pos} byte(s) left before the check byte"
            )
        out.append(NodeData(as_role(role), nid, frame[pos : pos + n]))
        pos += n
    if pos != end:
        raise length_error(ftype, offset, len(frame), pos + 1, count)
    return tuple(out)


def pack_data_blocks(ftype: FrameType, nodes: Sequence[NodeData], id_size: int) -> bytes:
    parts = []
    for i, n in enumerate(nodes):
        if not 0 <= n.id < 1 << (8 * id_size) or not 0 <= int(n.role) <= 0xFF or len(n.data) > 0xFFFF:
            raise FrameError(f"{ftype.name}: node {i} has role {n.role}, id {n.id}, {len(n.data)} data bytes")
        parts.append(
            bytes((int(n.role),)) + n.id.to_bytes(id_size, "little") + len(n.data).to_bytes(2, "little")
        )
        parts.append(bytes(n.data))
    return b"".join(parts)


def seal_nodes(ftype: FrameType, head: Layout, obj: object, count: int, blocks: bytes) -> bytes:
    """Encode head fields taken from ``obj``, the node count and the packed blocks into a full frame."""
    if not 0 <= count <= 0xFF:
        raise FrameError(f"{ftype.name}: {count} nodes; expected 0..255 (valid_node_count is one byte)")
    values = {name: getattr(obj, name) for name in head.names}
    return seal_frame(ftype, head.pack(values) + bytes((count,)) + blocks)


def pack_fixed_blocks(block: Layout, nodes: Sequence[Any], reserved_size: int = 0) -> bytes:
    parts = []
    for n in nodes:
        values = {name: getattr(n, name) for name in block.names}
        if reserved_size and not n.reserved:
            values["reserved"] = bytes(reserved_size)
        parts.append(block.pack(values))
    return b"".join(parts)


def ranging_blocks(
    anchor_ids: npt.ArrayLike,
    distances_m: npt.ArrayLike,
    fp_rssi_db: npt.ArrayLike | None,
    rx_rssi_db: npt.ArrayLike | None,
    anchor_role: int,
    reserved: bytes,
) -> tuple[NodeRange, ...]:
    """Blocks for a tag's ranges to anchors; entries whose distance is NaN are left out."""
    ids = np.asarray(anchor_ids, dtype=np.int64).reshape(-1)
    dis = np.asarray(distances_m, dtype=np.float64).reshape(-1)
    fp = (
        np.full(dis.shape, -82.0)
        if fp_rssi_db is None
        else np.broadcast_to(np.asarray(fp_rssi_db, float), dis.shape)
    )
    rx = (
        np.full(dis.shape, -80.0)
        if rx_rssi_db is None
        else np.broadcast_to(np.asarray(rx_rssi_db, float), dis.shape)
    )
    if ids.shape != dis.shape:
        raise FrameError(
            f"from_ranges: anchor_ids shape {ids.shape} differs from distances_m shape {dis.shape}"
        )
    fp = np.round(fp * 2.0) / 2.0  # the wire holds rssi in half-dB steps
    rx = np.round(rx * 2.0) / 2.0
    return tuple(
        NodeRange(
            as_role(anchor_role), int(ids[i]), round(float(dis[i]), 3), float(fp[i]), float(rx[i]), reserved
        )
        for i in range(dis.size)
        if not math.isnan(dis[i])
    )


# --- NODE_FRAME0 --------------------------------------------------------------------------------------

_NF0_HEAD = Layout(
    "NODE_FRAME0", 4, [Field("role", 4, "u8"), Field("id", 5, "u8"), Field("reserved", 6, "raw", 4)]
)


@dataclass(frozen=True, slots=True)
class NodeFrame0:
    """LINKTRACK_NODE_FRAME0 (data-transfer modes): data blocks received from other nodes."""

    FRAME_TYPE: ClassVar[FrameType] = FrameType.NODE_FRAME0

    role: int = Role.NODE
    id: int = 0
    nodes: tuple[NodeData, ...] = ()
    reserved: bytes = bytes(4)

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview, offset: int = 0) -> NodeFrame0:
        frame, values, count = head_and_count(cls.FRAME_TYPE, _NF0_HEAD, data, offset)
        return cls(nodes=data_blocks(cls.FRAME_TYPE, frame, offset, count, _NF0_HEAD.end + 1, 1), **values)

    def encode(self) -> bytes:
        blocks = pack_data_blocks(self.FRAME_TYPE, self.nodes, 1)
        return seal_nodes(self.FRAME_TYPE, _NF0_HEAD, self, len(self.nodes), blocks)


# --- NODE_FRAME1 --------------------------------------------------------------------------------------

_NF1_HEAD = Layout(
    "NODE_FRAME1",
    4,
    [
        Field("role", 4, "u8"),
        Field("id", 5, "u8"),
        Field("system_time_ms", 6, "u32"),
        Field("local_time_ms", 10, "u32"),
        Field("reserved", 14, "raw", 10),
        Field("voltage_v", 24, "u16", 1, 1000.0),
    ],
)
_NF1_BLOCK = Layout(
    "NODE_FRAME1 block",
    0,
    [
        Field("role", 0, "u8"),
        Field("id", 1, "u8"),
        Field("pos_m", 2, "i24", 3, 1000.0),
        Field("reserved", 11, "raw", 9),
    ],
)


@dataclass(frozen=True, slots=True)
class NodeFrame1:
    """LINKTRACK_NODE_FRAME1: positions of other nodes (system_time comes before local_time here)."""

    FRAME_TYPE: ClassVar[FrameType] = FrameType.NODE_FRAME1

    role: int = Role.ANCHOR
    id: int = 0
    system_time_ms: int = 0
    local_time_ms: int = 0
    voltage_v: float = 5.0
    nodes: tuple[NodePosition, ...] = ()
    reserved: bytes = bytes(10)

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview, offset: int = 0) -> NodeFrame1:
        frame, values, count = head_and_count(cls.FRAME_TYPE, _NF1_HEAD, data, offset)
        nodes = fixed_blocks(
            cls.FRAME_TYPE, frame, offset, count, _NF1_HEAD.end + 1, _NF1_BLOCK, NodePosition
        )
        return cls(nodes=nodes, **values)

    def encode(self) -> bytes:
        blocks = pack_fixed_blocks(_NF1_BLOCK, self.nodes)
        return seal_nodes(self.FRAME_TYPE, _NF1_HEAD, self, len(self.nodes), blocks)


# --- NODE_FRAME2 --------------------------------------------------------------------------------------

_NF2_HEAD = Layout(
    "NODE_FRAME2",
    4,
    [
        Field("role", 4, "u8"),
        Field("id", 5, "u8"),
        Field("system_time_ms", 6, "u32"),
        Field("eop_m", 10, "u8", 3, 100.0),
        Field("pos_m", 13, "i24", 3, 1000.0),
        Field("vel_mps", 22, "i24", 3, 10000.0),
        Field("reserved0", 31, "raw", 9),
        Field("gyro_radps", 40, "f32", 3),
        Field("acc_mps2", 52, "f32", 3),
        Field("reserved1", 64, "raw", 12),
        Field("angle_rad", 76, "i16", 3, 100.0 * _DEG),
        Field("quaternion", 82, "f32", 4),
        Field("reserved2", 98, "raw", 4),
        Field("local_time_ms", 102, "u32"),
        Field("reserved3", 106, "raw", 10),
        Field("voltage_v", 116, "u16", 1, 1000.0),
    ],
)
_RANGE_FIELDS = [
    Field("role", 0, "u8"),
    Field("id", 1, "u8"),
    Field("dis_m", 2, "i24", 1, 1000.0),
    Field("fp_rssi_db", 5, "u8", 1, -2.0),
    Field("rx_rssi_db", 6, "u8", 1, -2.0),
]
_NF2_BLOCK = Layout("NODE_FRAME2 block", 0, [*_RANGE_FIELDS, Field("reserved", 7, "raw", 6)])
_NF3_BLOCK = Layout("NODE_FRAME3 block", 0, _RANGE_FIELDS)
_ZERO3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class NodeFrame2:
    """LINKTRACK_NODE_FRAME2 (tag, LP and DR_MODE0): the node's solution, IMU, and ranges to other nodes.

    Head attributes as in the module table, in SI units (pos_m, vel_mps, eop_m, gyro_radps, acc_mps2,
    angle_rad, quaternion, voltage_v; times in ms); ``nodes`` holds :class:`NodeRange` blocks with their
    6 reserved bytes; reserved0..reserved3 are the head's reserved bytes (9, 12, 4, 10).
    """

    FRAME_TYPE: ClassVar[FrameType] = FrameType.NODE_FRAME2

    role: int = Role.TAG
    id: int = 0
    system_time_ms: int = 0
    eop_m: tuple[float, ...] = _ZERO3
    pos_m: tuple[float, ...] = _ZERO3
    vel_mps: tuple[float, ...] = _ZERO3
    gyro_radps: tuple[float, ...] = _ZERO3
    acc_mps2: tuple[float, ...] = _ZERO3
    angle_rad: tuple[float, ...] = _ZERO3
    quaternion: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0)
    local_time_ms: int = 0
    voltage_v: float = 5.0
    nodes: tuple[NodeRange, ...] = ()
    reserved0: bytes = bytes(9)
    reserved1: bytes = bytes(12)
    reserved2: bytes = bytes(4)
    reserved3: bytes = bytes(10)

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview, offset: int = 0) -> NodeFrame2:
        frame, values, count = head_and_count(cls.FRAME_TYPE, _NF2_HEAD, data, offset)
        nodes = fixed_blocks(cls.FRAME_TYPE, frame, offset, count, _NF2_HEAD.end + 1, _NF2_BLOCK, NodeRange)
        return cls(nodes=nodes, **values)

    def encode(self) -> bytes:
        blocks = pack_fixed_blocks(_NF2_BLOCK, self.nodes, reserved_size=6)
        return seal_nodes(self.FRAME_TYPE, _NF2_HEAD, self, len(self.nodes), blocks)

    @classmethod
    def from_ranges(
        cls,
        node_id: int,
        anchor_ids: npt.ArrayLike,
        distances_m: npt.ArrayLike,
        local_time_ms: int = 0,
        system_time_ms: int = 0,
        pos_m: Sequence[float] = _ZERO3,
        fp_rssi_db: npt.ArrayLike | None = None,
        rx_rssi_db: npt.ArrayLike | None = None,
        voltage_v: float = 5.0,
        role: int = Role.TAG,
        anchor_role: int = Role.ANCHOR,
    ) -> NodeFrame2:
        """Build a tag's frame from its ranges (M,) metres to anchors ``anchor_ids`` (M,); NaN -> no block.

        rssi (M,) in dB default to -82 (first path) and -80 (total); distances are rounded to mm.
        """
        nodes = ranging_blocks(anchor_ids, distances_m, fp_rssi_db, rx_rssi_db, anchor_role, bytes(6))
        return cls(
            role=as_role(int(role)),
            id=int(node_id),
            system_time_ms=int(system_time_ms),
            local_time_ms=int(local_time_ms),
            pos_m=tuple(round(float(p), 3) for p in pos_m),
            voltage_v=float(voltage_v),
            nodes=nodes,
        )


# --- NODE_FRAME3 --------------------------------------------------------------------------------------

NODE3_HEAD_FIELDS = [
    Field("role", 4, "u8"),
    Field("id", 5, "u8"),
    Field("local_time_ms", 6, "u32"),
    Field("system_time_ms", 10, "u32"),
    Field("reserved", 14, "raw", 4),
    Field("voltage_v", 18, "u16", 1, 1000.0),
]
_NF3_HEAD = Layout("NODE_FRAME3", 4, NODE3_HEAD_FIELDS)


@dataclass(frozen=True, slots=True)
class NodeFrame3:
    """LINKTRACK_NODE_FRAME3 (tag): ranges with rssi to other nodes; 7-byte blocks; local_time first."""

    FRAME_TYPE: ClassVar[FrameType] = FrameType.NODE_FRAME3

    role: int = Role.TAG
    id: int = 0
    local_time_ms: int = 0
    system_time_ms: int = 0
    voltage_v: float = 5.0
    nodes: tuple[NodeRange, ...] = ()
    reserved: bytes = field(default=bytes(4))

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview, offset: int = 0) -> NodeFrame3:
        frame, values, count = head_and_count(cls.FRAME_TYPE, _NF3_HEAD, data, offset)
        nodes = fixed_blocks(cls.FRAME_TYPE, frame, offset, count, _NF3_HEAD.end + 1, _NF3_BLOCK, NodeRange)
        return cls(nodes=nodes, **values)

    def encode(self) -> bytes:
        blocks = pack_fixed_blocks(_NF3_BLOCK, self.nodes)
        return seal_nodes(self.FRAME_TYPE, _NF3_HEAD, self, len(self.nodes), blocks)

    @classmethod
    def from_ranges(
        cls,
        node_id: int,
        anchor_ids: npt.ArrayLike,
        distances_m: npt.ArrayLike,
        local_time_ms: int = 0,
        system_time_ms: int = 0,
        fp_rssi_db: npt.ArrayLike | None = None,
        rx_rssi_db: npt.ArrayLike | None = None,
        voltage_v: float = 5.0,
        role: int = Role.TAG,
        anchor_role: int = Role.ANCHOR,
    ) -> NodeFrame3:
        """Build a tag's frame from its ranges (M,) metres to anchors ``anchor_ids`` (M,); NaN -> no block.

        rssi (M,) in dB default to -82 (first path) and -80 (total); distances are rounded to mm.
        """
        nodes = ranging_blocks(anchor_ids, distances_m, fp_rssi_db, rx_rssi_db, anchor_role, b"")
        return cls(
            role=as_role(int(role)),
            id=int(node_id),
            local_time_ms=int(local_time_ms),
            system_time_ms=int(system_time_ms),
            voltage_v=float(voltage_v),
            nodes=nodes,
        )
