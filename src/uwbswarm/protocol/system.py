"""Configuration and status frames: SETTING_FRAME0, ERROR_FRAME0, NLINK_SYSTEM_COMMON_FRAME0 (sum check).

LINKTRACK_SETTING_FRAME0 (``54 00``, 128 bytes, read reply and write command):

======  ===========================  ======  ================================================
offset  field                        offset  field
======  ===========================  ======  ================================================
2       mix (bit 0: 1 = read)        17      mode (low nibble: LP_MODE0 = 0 .. DR_MODE0 = 10)
3       role                         18      reserved
4       math_model                   19      protocol (0 ANCHOR_FRAME0 .. 8 NODE_FRAME6, 0x80 NMEA)
5       uart_baudrate u24            20      tx_gain (raw / 2 dB)
8       system_ch                    21      reserved 3
9       id                           24      node_capacity
10      update_rate u16 (Hz)         25      reserved 2
12      system_id                    27      local_time u32 (ms)
13      reserved                     31      reserved 5
14      on_off (bit 0 = LED)         36      anchor_group_index (0: A0-A9, 1: A10-A19, ...)
15      reserved                     37      10 anchors x 3 x int24 x1000 m (raw 0x800260 = invalid)
16      filter_property              127     checksum
======  ===========================  ======  ================================================

LINKTRACK_ERROR_FRAME0 (``54 FA``, length u16 at 2 = 32): 4 role, 5 id, 6 local_time u32, 10 reserved 4,
14 error_type (bits: 0 node repeat, 1 setting error, 2 anchor coordinate error, 3 restart, 4 hard fault,
5 uwb tx error, 6 pos abnormal zero, 7 dt length exceeded), 15 reserved 2, 17 error marks 3 x u8, 20 reserved
11, 31 checksum.

NLINK_SYSTEM_COMMON_FRAME0 (``52 00``, 32 bytes): 2 reserved, 3 product version l, h, 5 hardware version
l, h, 7 firmware version b, l, m, h (printed h.m.l.b), 11 reserved 8, 19 uart_baudrate u24, 22 role, 23 id,
24 reserved 7, 31 checksum.

Bytes the documents leave unnamed are carried as reserved so that round trips stay exact.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from uwbswarm.errors import FrameError
from uwbswarm.protocol.wire import Field, FrameType, Layout, Role, as_role, frame_bytes, seal_frame

__all__ = ["INVALID_ANCHOR_M", "ErrorFrame0", "SettingFrame0", "SystemCommonFrame0"]

#: Decoded value of the int24 0x800260 that SETTING_FRAME0 uses for "no anchor coordinate", metres.
INVALID_ANCHOR_M = -8388.0

_SETTING = Layout(
    "SETTING_FRAME0",
    2,
    [
        Field("mix", 2, "u8"),
        Field("role", 3, "u8"),
        Field("math_model", 4, "u8"),
        Field("uart_baudrate", 5, "u24"),
        Field("system_ch", 8, "u8"),
        Field("id", 9, "u8"),
        Field("update_rate_hz", 10, "u16"),
        Field("system_id", 12, "u8"),
        Field("reserved0", 13, "raw", 1),
        Field("on_off", 14, "u8"),
        Field("reserved1", 15, "raw", 1),
        Field("filter_property", 16, "u8"),
        Field("mode", 17, "u8"),
        Field("reserved2", 18, "raw", 1),
        Field("protocol", 19, "u8"),
        Field("tx_gain_db", 20, "u8", 1, 2.0),
        Field("reserved3", 21, "raw", 3),
        Field("node_capacity", 24, "u8"),
        Field("reserved4", 25, "raw", 2),
        Field("local_time_ms", 27, "u32"),
        Field("reserved5", 31, "raw", 5),
        Field("anchor_group_index", 36, "u8"),
        Field("anchors_m", 37, "i24", 30, 1000.0),
    ],
)


def _values(layout: Layout, frame: bytes) -> dict[str, Any]:
    values = layout.unpack(frame)
    if "role" in values:
        values["role"] = as_role(values["role"])
    return values


@dataclass(frozen=True, slots=True)
class SettingFrame0:
    """LINKTRACK_SETTING_FRAME0: a module's configuration (read reply or write command), 128 bytes.

    ``anchors_m`` holds 10 (x, y, z) tuples in metres for anchors ``10 * anchor_group_index + i``;
    :data:`INVALID_ANCHOR_M` marks an unset coordinate. ``tx_gain_db`` is in dB, ``update_rate_hz`` in Hz,
    ``uart_baudrate`` in bit/s. ``mode`` and ``protocol`` are the raw codes of the module table.
    """

    FRAME_TYPE: ClassVar[FrameType] = FrameType.SETTING_FRAME0
    LENGTH: ClassVar[int] = 128

    mix: int = 1
    role: int = Role.ANCHOR
    math_model: int = 0
    uart_baudrate: int = 921600
    system_ch: int = 0
    id: int = 0
    update_rate_hz: int = 50
    system_id: int = 0
    on_off: int = 1
    filter_property: int = 0
    mode: int = 0
    protocol: int = 0
    tx_gain_db: float = 33.5
    node_capacity: int = 0
    local_time_ms: int = 0
    anchor_group_index: int = 0
    anchors_m: tuple[tuple[float, ...], ...] = ((INVALID_ANCHOR_M,) * 3,) * 10
    reserved0: bytes = bytes(1)
    reserved1: bytes = bytes(1)
    reserved2: bytes = bytes(1)
    reserved3: bytes = bytes(3)
    reserved4: bytes = bytes(2)
    reserved5: bytes = bytes(5)

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview, offset: int = 0) -> SettingFrame0:
        values = _values(_SETTING, frame_bytes(data, offset, cls.FRAME_TYPE))
        flat = values["anchors_m"]
        values["anchors_m"] = tuple(tuple(flat[i : i + 3]) for i in range(0, 30, 3))
        return cls(**values)

    def encode(self) -> bytes:
        values = {name: getattr(self, name) for name in _SETTING.names}
        flat = [c for xyz in self.anchors_m for c in xyz]
        if len(self.anchors_m) != 10 or len(flat) != 30:
            raise FrameError(
                f"SETTING_FRAME0: anchors_m holds {len(self.anchors_m)} anchors; expected 10 (x, y, z)"
            )
        values["anchors_m"] = flat
        return seal_frame(self.FRAME_TYPE, _SETTING.pack(values))


_ERROR = Layout(
    "ERROR_FRAME0",
    4,
    [
        Field("role", 4, "u8"),
        Field("id", 5, "u8"),
        Field("local_time_ms", 6, "u32"),
        Field("reserved0", 10, "raw", 4),
        Field("error_type", 14, "u8"),
        Field("reserved1", 15, "raw", 2),
        Field("error_marks", 17, "u8", 3),
        Field("reserved2", 20, "raw", 11),
    ],
)

_ERROR_BITS = (
    "node repeat",
    "setting error",
    "anchor coordinate error",
    "restart",
    "hard fault",
    "uwb tx error",
    "pos abnormal zero",
    "dt length exceeded",
)


@dataclass(frozen=True, slots=True)
class ErrorFrame0:
    """LINKTRACK_ERROR_FRAME0: error flags of a node (32 bytes, length field at 2)."""

    FRAME_TYPE: ClassVar[FrameType] = FrameType.ERROR_FRAME0

    role: int = Role.ANCHOR
    id: int = 0
    local_time_ms: int = 0
    error_type: int = 0
    error_marks: tuple[int, ...] = (0, 0, 0)
    reserved0: bytes = bytes(4)
    reserved1: bytes = bytes(2)
    reserved2: bytes = bytes(11)

    @property
    def errors(self) -> tuple[str, ...]:
        """Names of the error bits set in ``error_type``."""
        return tuple(name for bit, name in enumerate(_ERROR_BITS) if self.error_type >> bit & 1)

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview, offset: int = 0) -> ErrorFrame0:
        return cls(**_values(_ERROR, frame_bytes(data, offset, cls.FRAME_TYPE)))

    def encode(self) -> bytes:
        values = {name: getattr(self, name) for name in _ERROR.names}
        return seal_frame(self.FRAME_TYPE, _ERROR.pack(values))


_COMMON = Layout(
    "SYSTEM_COMMON_FRAME0",
    2,
    [
        Field("reserved0", 2, "raw", 1),
        Field("product_version_raw", 3, "u8", 2),
        Field("hardware_version_raw", 5, "u8", 2),
        Field("firmware_version_raw", 7, "u8", 4),
        Field("reserved1", 11, "raw", 8),
        Field("uart_baudrate", 19, "u24"),
        Field("role", 22, "u8"),
        Field("id", 23, "u8"),
        Field("reserved2", 24, "raw", 7),
    ],
)


@dataclass(frozen=True, slots=True)
class SystemCommonFrame0:
    """NLINK_SYSTEM_COMMON_FRAME0: product, hardware and firmware versions, baud rate, role and id.

    The ``*_raw`` tuples hold the bytes in wire order (low byte first); the ``*_version`` properties print
    them the way the vendor tools do (firmware ``a2 02 00 04`` -> ``"4.0.2.162"``).
    """

    FRAME_TYPE: ClassVar[FrameType] = FrameType.SYSTEM_COMMON_FRAME0
    LENGTH: ClassVar[int] = 32

    product_version_raw: tuple[int, ...] = (0, 0)
    hardware_version_raw: tuple[int, ...] = (0, 0)
    firmware_version_raw: tuple[int, ...] = (0, 0, 0, 0)
    uart_baudrate: int = 921600
    role: int = Role.CONSOLE
    id: int = 0
    reserved0: bytes = bytes(1)
    reserved1: bytes = bytes(8)
    reserved2: bytes = bytes(7)

    @property
    def product_version(self) -> str:
        return f"{self.product_version_raw[1]}.{self.product_version_raw[0]}"

    @property
    def hardware_version(self) -> str:
        return f"{self.hardware_version_raw[1]}.{self.hardware_version_raw[0]}"

    @property
    def firmware_version(self) -> str:
        return ".".join(str(b) for b in reversed(self.firmware_version_raw))

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview, offset: int = 0) -> SystemCommonFrame0:
        return cls(**_values(_COMMON, frame_bytes(data, offset, cls.FRAME_TYPE)))

    def encode(self) -> bytes:
        values = {name: getattr(self, name) for name in _COMMON.names}
        return seal_frame(self.FRAME_TYPE, _COMMON.pack(values))
