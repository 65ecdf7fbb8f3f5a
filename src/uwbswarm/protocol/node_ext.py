"""LinkTrack NODE frames added after NLink V1.3: NODE_FRAME4, AOA_NODE_FRAME0, NODE_FRAME5, NODE_FRAME6.

- NODE_FRAME4 (``55 06``): head as NODE_FRAME3 (4 role, 5 id, 6 local_time u32, 10 system_time u32,
  14 reserved 4, 18 voltage u16 x1000), 20 tag count; per tag: tag_id u8, 2 reserved, tag_voltage u8 x20,
  anchor_quantity u8, then anchor_quantity x {anchor_id u8, dis i24 x1000}.
- AOA_NODE_FRAME0 (``55 07``): head as NODE_FRAME3, 20 count; 11-byte blocks: role, id, dis i24 x1000,
  angle i16 x100 deg, fp_rssi u8, rx_rssi u8, reserved 2.
- NODE_FRAME5 (``55 08``): 4 role, 5 id u32, 9 local_time u32, 13 system_time u32, 17 reserved 4, 21 voltage
  u16 x1000, 23 count; 10-byte blocks: role, id u32, dis i24 x1000, fp_rssi, rx_rssi.
- NODE_FRAME6 (``55 09``): 4 role, 5 id u32, 9 reserved 4, 13 count; blocks: role, id u32, data_length u16,
  data.

NODE_FRAME5 and NODE_FRAME6 are the DR_MODE1 frames: ids are four bytes and a block's role byte holds a node
number. rssi in dB (wire u8 = dB x -2), angles in radians, distances in metres, times in ms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from uwbswarm.errors import FrameError
from uwbswarm.protocol.node import (
    NODE3_HEAD_FIELDS,
    NodeData,
    NodeRange,
    data_blocks,
    fixed_blocks,
    head_and_count,
    length_error,
    pack_data_blocks,
    pack_fixed_blocks,
    seal_nodes,
)
from uwbswarm.protocol.wire import Field, FrameType, Layout, Role

__all__ = ["AnchorRange", "AoaNode", "AoaNodeFrame0", "NodeFrame4", "NodeFrame5", "NodeFrame6", "TagRanges"]

_DEG = 180.0 / math.pi


@dataclass(frozen=True, slots=True)
class AnchorRange:
    """One anchor entry of a NODE_FRAME4 tag block: anchor id and distance (metres)."""

    id: int
    dis_m: float


@dataclass(frozen=True, slots=True)
class TagRanges:
    """A NODE_FRAME4 tag block: the tag, its battery voltage (V, wire u8 x20) and its anchor distances."""

    tag_id: int
    tag_voltage_v: float
    anchors: tuple[AnchorRange, ...]
    reserved: bytes = bytes(2)


_NF4_HEAD = Layout("NODE_FRAME4", 4, NODE3_HEAD_FIELDS)


@dataclass(frozen=True, slots=True)
class NodeFrame4:
    """LINKTRACK_NODE_FRAME4 (anchor/console): distances from every working tag to the anchors."""

    FRAME_TYPE: ClassVar[FrameType] = FrameType.NODE_FRAME4

    role: int = Role.ANCHOR
    id: int = 0
    local_time_ms: int = 0
    system_time_ms: int = 0
    voltage_v: float = 5.0
    tags: tuple[TagRanges, ...] = ()
    reserved: bytes = bytes(4)

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview, offset: int = 0) -> NodeFrame4:
        ftype = cls.FRAME_TYPE
        frame, values, count = head_and_count(ftype, _NF4_HEAD, data, offset)
        pos = _NF4_HEAD.end + 1
        end = len(frame) - 1
        tags = []
        for i in range(count):
            if pos + 5 > end:
                raise FrameError(
                    f"{ftype.name} at offset {offset}: tag block {i} of {count} runs past the frame end"
                )
            n = frame[pos + 4]
            if pos + 5 + 4 * n > end:
                raise FrameError(
                    f"{ftype.name} at offset {offset}: tag block {i} field 'anchor_quantity' is {n}; "
                    f"only {end - pos - 5} byte(s) left before the check byte"
                )
            anchors = tuple(
                AnchorRange(frame[p], int.from_bytes(frame[p + 1 : p + 4], "little", signed=True) / 1000.0)
                for p in range(pos + 5, pos + 5 + 4 * n, 4)
            )
            tags.append(TagRanges(frame[pos], frame[pos + 3] / 20.0, anchors, frame[pos + 1 : pos + 3]))
            pos += 5 + 4 * n
        if pos != end:
            raise length_error(ftype, offset, len(frame), pos + 1, count)
        return cls(tags=tuple(tags), **values)

    def encode(self) -> bytes:
        parts = []
        for i, t in enumerate(self.tags):
            volt = round(t.tag_voltage_v * 20.0)
            if not (
                0 <= t.tag_id <= 0xFF
                and 0 <= volt <= 0xFF
                and len(t.anchors) <= 0xFF
                and len(t.reserved) == 2
            ):
                raise FrameError(
                    f"NODE_FRAME4: tag {i} has id {t.tag_id}, tag_voltage_v {t.tag_voltage_v}, "
                    f"{len(t.anchors)} anchors; expected bytes 0..255 (voltage x20)"
                )
            parts.append(bytes((t.tag_id,)) + bytes(t.reserved) + bytes((volt, len(t.anchors))))
            for a in t.anchors:
                raw = round(a.dis_m * 1000.0)
                if not (0 <= a.id <= 0xFF and -0x800000 <= raw <= 0x7FFFFF):
                    raise FrameError(
                        f"NODE_FRAME4: tag {i} anchor {a.id} dis_m {a.dis_m} does not fit int24 mm"
                    )
                parts.append(bytes((a.id,)) + raw.to_bytes(3, "little", signed=True))
        return seal_nodes(self.FRAME_TYPE, _NF4_HEAD, self, len(self.tags), b"".join(parts))


@dataclass(frozen=True, slots=True)
class AoaNode:
    """An AOA_NODE_FRAME0 block: distance (m), angle of arrival (rad, wire i16 x100 deg), rssi (dB)."""

    role: int
    id: int
    dis_m: float
    angle_rad: float
    fp_rssi_db: float
    rx_rssi_db: float
    reserved: bytes = bytes(2)


_AOA_HEAD = Layout("AOA_NODE_FRAME0", 4, NODE3_HEAD_FIELDS)
_AOA_BLOCK = Layout(
    "AOA_NODE_FRAME0 block",
    0,
    [
        Field("role", 0, "u8"),
        Field("id", 1, "u8"),
        Field("dis_m", 2, "i24", 1, 1000.0),
        Field("angle_rad", 5, "i16", 1, 100.0 * _DEG),
        Field("fp_rssi_db", 7, "u8", 1, -2.0),
        Field("rx_rssi_db", 8, "u8", 1, -2.0),
        Field("reserved", 9, "raw", 2),
    ],
)


@dataclass(frozen=True, slots=True)
class AoaNodeFrame0:
    """LINKTRACK_AOA_NODE_FRAME0: distance and angle of arrival to each node; 11-byte blocks."""

    FRAME_TYPE: ClassVar[FrameType] = FrameType.AOA_NODE_FRAME0

    role: int = Role.TAG
    id: int = 0
    local_time_ms: int = 0
    system_time_ms: int = 0
    voltage_v: float = 5.0
    nodes: tuple[AoaNode, ...] = ()
    reserved: bytes = bytes(4)

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview, offset: int = 0) -> AoaNodeFrame0:
        frame, values, count = head_and_count(cls.FRAME_TYPE, _AOA_HEAD, data, offset)
        nodes = fixed_blocks(cls.FRAME_TYPE, frame, offset, count, _AOA_HEAD.end + 1, _AOA_BLOCK, AoaNode)
        return cls(nodes=nodes, **values)

    def encode(self) -> bytes:
        blocks = pack_fixed_blocks(_AOA_BLOCK, self.nodes)
        return seal_nodes(self.FRAME_TYPE, _AOA_HEAD, self, len(self.nodes), blocks)


_NF5_HEAD = Layout(
    "NODE_FRAME5",
    4,
    [
        Field("role", 4, "u8"),
        Field("id", 5, "u32"),
        Field("local_time_ms", 9, "u32"),
        Field("system_time_ms", 13, "u32"),
        Field("reserved", 17, "raw", 4),
        Field("voltage_v", 21, "u16", 1, 1000.0),
    ],
)
_NF5_BLOCK = Layout(
    "NODE_FRAME5 block",
    0,
    [
        Field("role", 0, "u8"),
        Field("id", 1, "u32"),
        Field("dis_m", 5, "i24", 1, 1000.0),
        Field("fp_rssi_db", 8, "u8", 1, -2.0),
        Field("rx_rssi_db", 9, "u8", 1, -2.0),
    ],
)


@dataclass(frozen=True, slots=True)
class NodeFrame5:
    """LINKTRACK_NODE_FRAME5 (DR_MODE1): ranges with rssi to other nodes, four-byte ids, 10-byte blocks."""

    FRAME_TYPE: ClassVar[FrameType] = FrameType.NODE_FRAME5

    role: int = Role.NODE
    id: int = 0
    local_time_ms: int = 0
    system_time_ms: int = 0
    voltage_v: float = 5.0
    nodes: tuple[NodeRange, ...] = ()
    reserved: bytes = bytes(4)

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview, offset: int = 0) -> NodeFrame5:
        frame, values, count = head_and_count(cls.FRAME_TYPE, _NF5_HEAD, data, offset)
        nodes = fixed_blocks(cls.FRAME_TYPE, frame, offset, count, _NF5_HEAD.end + 1, _NF5_BLOCK, NodeRange)
        return cls(nodes=nodes, **values)

    def encode(self) -> bytes:
        blocks = pack_fixed_blocks(_NF5_BLOCK, self.nodes)
        return seal_nodes(self.FRAME_TYPE, _NF5_HEAD, self, len(self.nodes), blocks)


_NF6_HEAD = Layout(
    "NODE_FRAME6", 4, [Field("role", 4, "u8"), Field("id", 5, "u32"), Field("reserved", 9, "raw", 4)]
)


@dataclass(frozen=True, slots=True)
class NodeFrame6:
    """LINKTRACK_NODE_FRAME6 (DR_MODE1 data transfer): data blocks from other nodes, four-byte ids."""

    FRAME_TYPE: ClassVar[FrameType] = FrameType.NODE_FRAME6

    role: int = Role.NODE
    id: int = 0
    nodes: tuple[NodeData, ...] = ()
    reserved: bytes = bytes(4)

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview, offset: int = 0) -> NodeFrame6:
        frame, values, count = head_and_count(cls.FRAME_TYPE, _NF6_HEAD, data, offset)
        return cls(nodes=data_blocks(cls.FRAME_TYPE, frame, offset, count, _NF6_HEAD.end + 1, 4), **values)

    def encode(self) -> bytes:
        blocks = pack_data_blocks(self.FRAME_TYPE, self.nodes, 4)
        return seal_nodes(self.FRAME_TYPE, _NF6_HEAD, self, len(self.nodes), blocks)
