"""The two fixed-length LinkTrack output frames: ANCHOR_FRAME0 (896 bytes) and TAG_FRAME0 (128 bytes).

LINKTRACK_ANCHOR_FRAME0 (``55 00``), emitted by an anchor or console in LP modes; the Zhang 2025 dataset
holds only this frame. Its last byte is a fixed ``0xEE``, not a checksum.

======  =====  ==========  ===============================================  =================
offset  size   type        field                                            scale / unit
======  =====  ==========  ===============================================  =================
0       1      u8          header 0x55
1       1      u8          function mark 0x00
2+27k   27     block k     k = 0..29, see below
812     67     raw         reserved (0xFF in dataset frames)
879     4      u32         local_time                                       ms
883     4      raw         reserved
887     2      u16         voltage                                          x1000 -> V
889     4      u32         system_time                                      ms
893     1      u8          id of the outputting node
894     1      u8          role of the outputting node                      :class:`Role`
895     1      u8          fixed 0xEE
======  =====  ==========  ===============================================  =================

Block k: id u8 (0xFF = invalid), role u8 (TAG = 2), pos 3 x int24 (x1000 -> m), dis0..dis7 8 x u16
(x100 -> m, tag to anchor A0..A7; 0 = no distance).

LINKTRACK_TAG_FRAME0 (``55 01``, sum check): 2 id, 3 role (id comes first here), 4 pos 3 x int24 (x1000 m),
13 vel 3 x int24 (x10000 m/s), 22 dis 8 x int24 (x1000 m), 46 gyro 3 x f32 (rad/s), 58 acc 3 x f32 (m/s^2),
70 reserved 12, 82 angle 3 x int16 (x100 deg), 88 quaternion 4 x f32, 104 reserved 4, 108 local_time u32 ms,
112 system_time u32 ms, 116 reserved 1, 117 eop 3 x u8 (x100 m), 120 voltage u16 (x1000 V), 122 reserved 5,
127 checksum.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from uwbswarm.errors import FrameError
from uwbswarm.protocol.wire import Field, FrameType, Layout, Role, as_role, frame_bytes, seal_frame

__all__ = ["ANCHOR_BLOCKS", "INVALID_ID", "AnchorFrame0", "AnchorTag", "TagFrame0"]

#: Number of tag blocks in ANCHOR_FRAME0.
ANCHOR_BLOCKS = 30
#: Number of anchor distances per block.
ANCHOR_DIS = 8
#: Id byte that marks an invalid block or node.
INVALID_ID = 0xFF

# Block k is id, role, 3 x int24 pos, 8 x u16 dis; the whole frame is one struct call (speed, see bench).
_ANCHOR_STRUCT = struct.Struct("<2x" + "BB3s3s3s8H" * ANCHOR_BLOCKS + "67sI4sHIBB1x")
_ANCHOR = FrameType.ANCHOR_FRAME0
_ANCHOR_TRAILER = struct.Struct("<67sI4sHIBB")
_BLOCK = struct.Struct("<BB3s3s3s8H")
_DEG = 180.0 / math.pi
# Blocks are immutable and repeat from frame to frame (the 0xFF blocks, a tag that did not move), so decoded
# blocks are memoised by their 27 raw bytes; this makes stream decoding of real captures about 5x faster.
_BLOCK_CACHE: dict[bytes, AnchorTag] = {}
_BLOCK_CACHE_SIZE = 4096
_BLOCK_STARTS = range(2, 812, 27)


@dataclass(frozen=True, slots=True)
class AnchorTag:
    """One 27-byte block of ANCHOR_FRAME0 (one tag as seen by the anchor network).

    Attributes
    ----------
    id : int
        Tag id byte; 0xFF marks an invalid block.
    role : int
        Role byte (:class:`Role` when known, TAG = 2).
    pos_m : tuple of 3 float
        Tag position (x, y, z), metres (wire: int24 mm).
    dis_m : tuple of 8 float
        Distances to anchors A0..A7, metres (wire: uint16 cm); 0.0 means no distance.
    """

    id: int
    role: int
    pos_m: tuple[float, float, float]
    dis_m: tuple[float, ...]

    @property
    def valid(self) -> bool:
        """True unless the id byte is 0xFF."""
        return self.id != INVALID_ID

    @property
    def dis_cm(self) -> tuple[int, ...]:
        """The raw uint16 distances, centimetres (exact inverse of the decoding)."""
        return tuple(round(d * 100.0) for d in self.dis_m)


def _i24(b: bytes) -> int:
    return int.from_bytes(b, "little", signed=True)


def _cache_block(raw: bytes) -> AnchorTag:
    if len(_BLOCK_CACHE) >= _BLOCK_CACHE_SIZE:
        _BLOCK_CACHE.clear()
    tag = _BLOCK_CACHE[raw] = _decode_block(raw)
    return tag


def _decode_block(raw: bytes) -> AnchorTag:
    v = _BLOCK.unpack(raw)
    pos = (_i24(v[2]) / 1000.0, _i24(v[3]) / 1000.0, _i24(v[4]) / 1000.0)
    return AnchorTag(v[0], as_role(v[1]), pos, tuple([d / 100.0 for d in v[5:]]))


def _put_i24(v: float, field: str) -> bytes:
    raw = round(v * 1000.0)
    if not -0x800000 <= raw <= 0x7FFFFF:
        raise FrameError(f"ANCHOR_FRAME0: field {field!r} = {v!r} m does not fit int24 mm")
    return raw.to_bytes(3, "little", signed=True)


@dataclass(frozen=True, slots=True)
class AnchorFrame0:
    """LINKTRACK_ANCHOR_FRAME0: distances from up to 30 tags to anchors A0..A7 (896 bytes).

    Two views: the vendor view (:meth:`valid_tags`: blocks whose id is not 0xFF) and the positional view
    (:meth:`positional_distances_cm`: block k is tag k whatever its id byte, as the Zhang dataset uses it).

    Attributes
    ----------
    blocks : tuple of 30 AnchorTag
    local_time_ms, system_time_ms : int
        Node clocks, milliseconds.
    voltage_v : float
        Supply voltage, volts.
    node_id, node_role : int
        Id and role of the outputting node.
    reserved0 : bytes
        The 67 reserved bytes at 812, kept for exact round trips.
    reserved1 : bytes
        The 4 reserved bytes at 883.
    """

    FRAME_TYPE: ClassVar[FrameType] = FrameType.ANCHOR_FRAME0
    LENGTH: ClassVar[int] = 896

    blocks: tuple[AnchorTag, ...]
    local_time_ms: int = 0
    system_time_ms: int = 0
    voltage_v: float = 5.0
    node_id: int = 0
    node_role: int = Role.ANCHOR
    reserved0: bytes = b"\xff" * 67
    reserved1: bytes = b"\x00" * 4

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview, offset: int = 0) -> AnchorFrame0:
        """Decode the frame at ``offset``; raises FrameError on header, tail or truncation."""
        frame = frame_bytes(data, offset, _ANCHOR)
        v = _ANCHOR_TRAILER.unpack_from(frame, 812)
        get = _BLOCK_CACHE.get
        blocks = [get(frame[k : k + 27]) or _cache_block(frame[k : k + 27]) for k in _BLOCK_STARTS]
        return cls(
            blocks=tuple(blocks),
            reserved0=v[0],
            local_time_ms=v[1],
            reserved1=v[2],
            voltage_v=v[3] / 1000.0,
            system_time_ms=v[4],
            node_id=v[5],
            node_role=as_role(v[6]),
        )

    def encode(self) -> bytes:
        """The 896 wire bytes; raises FrameError naming a field whose value does not fit."""
        if len(self.blocks) != ANCHOR_BLOCKS:
            raise FrameError(f"ANCHOR_FRAME0: {len(self.blocks)} blocks; expected exactly {ANCHOR_BLOCKS}")
        items: list[object] = []
        for k, b in enumerate(self.blocks):
            if len(b.pos_m) != 3 or len(b.dis_m) != ANCHOR_DIS:
                raise FrameError(f"ANCHOR_FRAME0: block {k} needs 3 pos_m and 8 dis_m values")
            dis = [round(d * 100.0) for d in b.dis_m]
            if not all(0 <= d <= 0xFFFF for d in dis):
                raise FrameError(f"ANCHOR_FRAME0: block {k} field 'dis_m' = {b.dis_m}; expected 0..655.35 m")
            items += [b.id, int(b.role)]
            items += [_put_i24(p, f"blocks[{k}].pos_m") for p in b.pos_m]
            items += dis
        volt = round(self.voltage_v * 1000.0)
        items += [self.reserved0, self.local_time_ms, self.reserved1, volt, self.system_time_ms]
        items += [self.node_id, int(self.node_role)]
        try:
            body = _ANCHOR_STRUCT.pack(*items)[2:-1]
        except struct.error as err:
            raise FrameError(f"ANCHOR_FRAME0: a field does not fit its wire type: {err}") from err
        return seal_frame(FrameType.ANCHOR_FRAME0, body)

    def valid_tags(self) -> tuple[AnchorTag, ...]:
        """Vendor view: the blocks whose id is not 0xFF, in block order (compacted as nlink_unpack does)."""
        return tuple(b for b in self.blocks if b.id != INVALID_ID)

    def positional_distances_cm(self) -> npt.NDArray[np.uint16]:
        """Positional view: the raw distances of block k regardless of its id, shape (30, 8), uint16 cm."""
        return np.array([b.dis_cm for b in self.blocks], dtype=np.uint16)

    @classmethod
    def from_ranges(
        cls,
        distances_m: npt.ArrayLike,
        tag_ids: npt.ArrayLike | None = None,
        positions_m: npt.ArrayLike | None = None,
        local_time_ms: int = 0,
        system_time_ms: int = 0,
        voltage_v: float = 5.0,
        node_id: int = 0,
        node_role: int = Role.ANCHOR,
    ) -> AnchorFrame0:
        """Build a frame from a tag x anchor range matrix (blocks 0..K-1 used, the rest invalid).

        Parameters
        ----------
        distances_m : (K, 8) float array, K <= 30
            Ranges from tag k to anchors A0..A7, metres; NaN (no range) becomes 0 on the wire. Rounded to cm.
        tag_ids : (K,) int array, optional
            Id byte of each used block; default 0..K-1.
        positions_m : (K, 3) float array, optional
            Tag positions, metres; default zeros. Rounded to mm.
        local_time_ms, system_time_ms : int
            Clocks, milliseconds.
        voltage_v : float
            Supply voltage, volts.
        node_id, node_role : int
            Outputting node.
        """
        dis = np.asarray(distances_m, dtype=np.float64)
        if dis.ndim != 2 or dis.shape[1] != ANCHOR_DIS or dis.shape[0] > ANCHOR_BLOCKS:
            raise FrameError(
                f"ANCHOR_FRAME0.from_ranges: distances_m has shape {dis.shape}; expected (K<=30, 8)"
            )
        k_used = dis.shape[0]
        ids = np.arange(k_used) if tag_ids is None else np.asarray(tag_ids, dtype=np.int64)
        pos = np.zeros((k_used, 3)) if positions_m is None else np.asarray(positions_m, dtype=np.float64)
        if ids.shape != (k_used,) or pos.shape != (k_used, 3):
            raise FrameError(
                f"ANCHOR_FRAME0.from_ranges: tag_ids shape {ids.shape} / positions_m shape {pos.shape}; "
                f"expected ({k_used},) and ({k_used}, 3)"
            )
        # Quantise to the wire resolution so that decode(encode(frame)) == frame.
        dis = np.where(np.isnan(dis), 0.0, np.round(dis * 100.0) / 100.0)
        pos = np.round(pos * 1000.0) / 1000.0
        blocks = [
            AnchorTag(int(ids[k]), Role.TAG, tuple(pos[k].tolist()), tuple(dis[k].tolist()))  # type: ignore[arg-type]
            for k in range(k_used)
        ]
        empty = AnchorTag(INVALID_ID, INVALID_ID, (0.0, 0.0, 0.0), (0.0,) * ANCHOR_DIS)
        blocks += [empty] * (ANCHOR_BLOCKS - k_used)
        return cls(
            blocks=tuple(blocks),
            local_time_ms=int(local_time_ms),
            system_time_ms=int(system_time_ms),
            voltage_v=float(voltage_v),
            node_id=int(node_id),
            node_role=as_role(int(node_role)),
        )


_TAG_LAYOUT = Layout(
    "TAG_FRAME0",
    2,
    [
        Field("id", 2, "u8"),
        Field("role", 3, "u8"),
        Field("pos_m", 4, "i24", 3, 1000.0),
        Field("vel_mps", 13, "i24", 3, 10000.0),
        Field("dis_m", 22, "i24", 8, 1000.0),
        Field("gyro_radps", 46, "f32", 3),
        Field("acc_mps2", 58, "f32", 3),
        Field("reserved0", 70, "raw", 12),
        Field("angle_rad", 82, "i16", 3, 100.0 * _DEG),
        Field("quaternion", 88, "f32", 4),
        Field("reserved1", 104, "raw", 4),
        Field("local_time_ms", 108, "u32"),
        Field("system_time_ms", 112, "u32"),
        Field("reserved2", 116, "raw", 1),
        Field("eop_m", 117, "u8", 3, 100.0),
        Field("voltage_v", 120, "u16", 1, 1000.0),
        Field("reserved3", 122, "raw", 5),
    ],
)


@dataclass(frozen=True, slots=True)
class TagFrame0:
    """LINKTRACK_TAG_FRAME0: a tag's own solution, IMU and distances (128 bytes, sum check).

    Attributes
    ----------
    id, role : int
    pos_m : (3,) tuple, metres
    vel_mps : (3,) tuple, m/s
    dis_m : (8,) tuple, metres, to anchors A0..A7
    gyro_radps : (3,) tuple, rad/s
    acc_mps2 : (3,) tuple, m/s^2
    angle_rad : (3,) tuple, radians (wire: int16 x100 degrees)
    quaternion : (4,) tuple (q0 q1 q2 q3)
    local_time_ms, system_time_ms : int, milliseconds
    eop_m : (3,) tuple, metres (estimated precision, wire u8 x100)
    voltage_v : float, volts
    reserved0..reserved3 : bytes
        Reserved bytes (12, 4, 1, 5) at 70, 104, 116, 122.
    """

    FRAME_TYPE: ClassVar[FrameType] = FrameType.TAG_FRAME0
    LENGTH: ClassVar[int] = 128

    id: int
    role: int
    pos_m: tuple[float, ...]
    vel_mps: tuple[float, ...]
    dis_m: tuple[float, ...]
    gyro_radps: tuple[float, ...]
    acc_mps2: tuple[float, ...]
    angle_rad: tuple[float, ...]
    quaternion: tuple[float, ...]
    local_time_ms: int
    system_time_ms: int
    eop_m: tuple[float, ...]
    voltage_v: float
    reserved0: bytes = bytes(12)
    reserved1: bytes = bytes(4)
    reserved2: bytes = bytes(1)
    reserved3: bytes = bytes(5)

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview, offset: int = 0) -> TagFrame0:
        """Decode the frame at ``offset``; raises FrameError on header, checksum or truncation."""
        frame = frame_bytes(data, offset, FrameType.TAG_FRAME0)
        values = _TAG_LAYOUT.unpack(frame)
        values["role"] = as_role(values["role"])
        return cls(**values)

    def encode(self) -> bytes:
        """The 128 wire bytes."""
        values = {name: getattr(self, name) for name in _TAG_LAYOUT.names}
        return seal_frame(FrameType.TAG_FRAME0, _TAG_LAYOUT.pack(values))
