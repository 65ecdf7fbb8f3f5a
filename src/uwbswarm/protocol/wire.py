"""Wire-level building blocks of the NLink protocol: frame codes, roles, check rules and byte layouts.

Every NLink frame starts with a header byte and a function mark; this module names those pairs
(:class:`FrameType`), gives the fixed length or the fixed part of each frame (:data:`SPECS`), implements the
two check rules (a fixed ``0xEE`` tail for ANCHOR_FRAME0, a one-byte sum for every other frame), and offers
:class:`Layout`, a declarative little-endian field table that decodes a run of bytes into scaled SI values
and encodes them back bit for bit.

==========================  ===========  ===========================================  ==========
frame                       header mark  length                                       check
==========================  ===========  ===========================================  ==========
ANCHOR_FRAME0               55 00        896 fixed                                    tail 0xEE
TAG_FRAME0                  55 01        128 fixed                                    sum
NODE_FRAME0 .. NODE_FRAME6  55 02..09    u16 at byte 2 (header and check included)   sum
AOA_NODE_FRAME0             55 07        u16 at byte 2                                sum
SETTING_FRAME0              54 00        128 fixed                                    sum
ERROR_FRAME0                54 FA        u16 at byte 2 (= 32)                         sum
SYSTEM_COMMON_FRAME0        52 00        32 fixed                                     sum
==========================  ===========  ===========================================  ==========

Multi-byte integers and floats are little-endian; int24/uint24 are three bytes; float32 is IEEE-754.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from uwbswarm.choice import IntChoice
from uwbswarm.errors import FrameError

__all__ = [
    "ANCHOR_TAIL",
    "SPECS",
    "Field",
    "FrameSpec",
    "FrameType",
    "Layout",
    "Role",
    "as_role",
    "check_sum",
    "frame_bytes",
    "frame_type_at",
    "seal_frame",
]

#: The fixed last byte of ANCHOR_FRAME0 (it is not a checksum).
ANCHOR_TAIL = 0xEE


class _Code(IntChoice):
    """A wire code that :meth:`parse` also finds by its vendor name (``LINKTRACK_`` / ``NLINK_`` prefix)."""

    @classmethod
    def normalise(cls, text: str) -> str:
        """The member name: upper-case, ``-`` as ``_``, without the vendor prefix."""
        key = super().normalise(text)
        for prefix in ("LINKTRACK_", "NLINK_"):
            key = key.removeprefix(prefix)
        return key


class FrameType(_Code):
    """NLink frame codes; the value is ``header << 8 | function mark`` (``0x5500`` is ANCHOR_FRAME0)."""

    __label__ = "frame type"

    ANCHOR_FRAME0 = 0x5500
    TAG_FRAME0 = 0x5501
    NODE_FRAME0 = 0x5502
    NODE_FRAME1 = 0x5503
    NODE_FRAME2 = 0x5504
    NODE_FRAME3 = 0x5505
    NODE_FRAME4 = 0x5506
    AOA_NODE_FRAME0 = 0x5507
    NODE_FRAME5 = 0x5508
    NODE_FRAME6 = 0x5509
    SETTING_FRAME0 = 0x5400
    ERROR_FRAME0 = 0x54FA
    SYSTEM_COMMON_FRAME0 = 0x5200

    @property
    def header(self) -> bytes:
        """The two leading bytes (header, function mark)."""
        return bytes((self.value >> 8, self.value & 0xFF))


class Role(_Code):
    """Node roles of the nlink_unpack role enum (NLink V1.4 calls 4 and 5 MASTER and SLAVE)."""

    __label__ = "role"

    NODE = 0
    ANCHOR = 1
    TAG = 2
    CONSOLE = 3
    DT_MASTER = 4
    DT_SLAVE = 5
    MONITOR = 6


_ROLE_OF: tuple[int, ...] = tuple(Role(i) if i in Role._value2member_map_ else i for i in range(256))


def as_role(value: int) -> int:
    """``Role(value)`` when the byte is a known role, else the plain integer (blocks may hold others)."""
    # A table lookup: Role(value) raising for every 0xFF block dominated the decoding time.
    return _ROLE_OF[value] if 0 <= value <= 0xFF else value


@dataclass(frozen=True, slots=True)
class FrameSpec:
    """How to find a frame in a stream.

    Attributes
    ----------
    frame_type : FrameType
    fixed_length : int or None
        Total length in bytes for fixed-length frames, None when a uint16 length sits at bytes 2..3.
    min_length : int
        Smallest valid total length (the fixed part plus the check byte for variable frames).
    max_length : int
        Largest length the stream decoder believes; caps a bogus length read inside a payload.
    """

    frame_type: FrameType
    fixed_length: int | None
    min_length: int
    max_length: int


def _var(ftype: FrameType, fixed_part: int, max_length: int) -> FrameSpec:
    return FrameSpec(ftype, None, fixed_part + 1, max_length)


def _fix(ftype: FrameType, length: int) -> FrameSpec:
    return FrameSpec(ftype, length, length, length)


# The caps: the node count is one byte, so a fixed-block NODE frame is at most fixed part + 255 blocks + 1.
# Frames whose blocks carry their own data length (NODE_FRAME0, NODE_FRAME6) and NODE_FRAME4 (tags with up to
# 8 anchors, 5 + 4*8 bytes each) get a 9 KiB ceiling so that a false header cannot hold a stream for long.
_DATA_FRAME_CAP = 9 * 1024

#: Frame specifications by type, in FrameType order.
SPECS: dict[FrameType, FrameSpec] = {
    s.frame_type: s
    for s in (
        _fix(FrameType.ANCHOR_FRAME0, 896),
        _fix(FrameType.TAG_FRAME0, 128),
        _var(FrameType.NODE_FRAME0, 11, _DATA_FRAME_CAP),
        _var(FrameType.NODE_FRAME1, 27, 27 + 255 * 20 + 1),
        _var(FrameType.NODE_FRAME2, 119, 119 + 255 * 13 + 1),
        _var(FrameType.NODE_FRAME3, 21, 21 + 255 * 7 + 1),
        _var(FrameType.NODE_FRAME4, 21, min(_DATA_FRAME_CAP, 21 + 255 * 37 + 1)),
        _var(FrameType.AOA_NODE_FRAME0, 21, 21 + 255 * 11 + 1),
        _var(FrameType.NODE_FRAME5, 24, 24 + 255 * 10 + 1),
        _var(FrameType.NODE_FRAME6, 14, _DATA_FRAME_CAP),
        _fix(FrameType.SETTING_FRAME0, 128),
        FrameSpec(FrameType.ERROR_FRAME0, None, 32, 32),
        _fix(FrameType.SYSTEM_COMMON_FRAME0, 32),
    )
}

_BY_HEADER: dict[int, FrameType] = {t.value: t for t in FrameType}


def frame_type_at(data: bytes | bytearray | memoryview, offset: int = 0) -> FrameType:
    """Identify the frame starting at ``offset`` from its header and function mark.

    Raises
    ------
    FrameError
        When fewer than two bytes remain or the pair is not an NLink header.
    """
    if offset < 0 or len(data) - offset < 2:
        raise FrameError(
            f"frame at offset {offset}: truncated, {max(len(data) - offset, 0)} byte(s) left; "
            "expected at least 2 (header, function mark)"
        )
    code = data[offset] << 8 | data[offset + 1]
    try:
        return _BY_HEADER[code]
    except KeyError:
        raise FrameError(
            f"frame at offset {offset}: field 'header' is {data[offset]:02X} {data[offset + 1]:02X}; "
            "expected an NLink header pair such as 55 00 (ANCHOR_FRAME0) or 55 05 (NODE_FRAME3)"
        ) from None


def check_sum(data: bytes | bytearray | memoryview) -> int:
    """The NLink sum check: ``sum(data) & 0xFF`` over every byte before the check byte."""
    return sum(data) & 0xFF


_INFO: dict[FrameType, tuple[str, int, int, int, int, int, bool]] = {
    t: (
        t.name,
        t.value >> 8,
        t.value & 0xFF,
        s.fixed_length or 0,
        s.min_length,
        s.max_length,
        t.name == "ANCHOR_FRAME0",
    )
    for t, s in SPECS.items()
}


def frame_bytes(data: bytes | bytearray | memoryview, offset: int, ftype: FrameType) -> bytes:
    """Cut out and verify one frame of type ``ftype`` starting at ``offset``.

    Checks, in this order: header pair, length (fixed, or the uint16 at bytes 2..3 within the type's bounds),
    truncation, then the check rule. Returns the frame's bytes (header to check byte).

    Raises
    ------
    FrameError
        Naming the frame type, offset, field and the values found and expected.
    """
    # Plain tuple of the type's constants: enum attribute access is slow and this runs once per frame.
    name, hi, lo, fixed, lo_len, hi_len, is_anchor = _INFO[ftype]
    avail = len(data) - offset
    if offset < 0 or avail < 2:
        raise FrameError(f"{name} at offset {offset}: truncated, {max(avail, 0)} byte(s) left; expected >= 2")
    if data[offset] != hi or data[offset + 1] != lo:
        raise FrameError(
            f"{name} at offset {offset}: field 'header' is {data[offset]:02X} {data[offset + 1]:02X}; "
            f"expected {ftype.header.hex(' ').upper()}"
        )
    if fixed:
        length = fixed
    else:
        if avail < 4:
            raise FrameError(f"{name} at offset {offset}: truncated, {avail} byte(s) left; expected >= 4")
        length = data[offset + 2] | data[offset + 3] << 8
        if not lo_len <= length <= hi_len:
            raise FrameError(
                f"{name} at offset {offset}: field 'length' is {length}; expected {lo_len}..{hi_len}"
            )
    if avail < length:
        raise FrameError(f"{name} at offset {offset}: truncated, {avail} of {length} byte(s) present")
    frame = bytes(data[offset : offset + length])
    if is_anchor:
        if frame[-1] != ANCHOR_TAIL:
            raise FrameError(
                f"{name} at offset {offset}: field 'tail' (byte {length - 1}) is 0x{frame[-1]:02X}; "
                f"expected 0x{ANCHOR_TAIL:02X}"
            )
    else:
        want = check_sum(memoryview(frame)[:-1])
        if frame[-1] != want:
            raise FrameError(
                f"{name} at offset {offset}: field 'checksum' (byte {length - 1}) is 0x{frame[-1]:02X}; "
                f"expected 0x{want:02X} (sum of bytes 0..{length - 2})"
            )
    return frame


def seal_frame(ftype: FrameType, body: bytes) -> bytes:
    """Finish a frame: prepend header and mark (and the uint16 length for variable frames), append the check.

    ``body`` is everything after the header pair (or after the length field) and before the check byte.
    """
    spec = SPECS[ftype]
    if spec.fixed_length is None:
        length = len(body) + 5
        if not spec.min_length <= length <= spec.max_length:
            raise FrameError(
                f"{ftype.name}: encoded length {length} is outside {spec.min_length}..{spec.max_length}"
            )
        head = ftype.header + length.to_bytes(2, "little")
    else:
        head = ftype.header
        if len(head) + len(body) + 1 != spec.fixed_length:
            raise FrameError(
                f"{ftype.name}: encoded length {len(head) + len(body) + 1}; expected {spec.fixed_length}"
            )
    out = head + body
    if ftype is FrameType.ANCHOR_FRAME0:
        return out + bytes((ANCHOR_TAIL,))
    return out + bytes((check_sum(out),))


# --- declarative layouts ------------------------------------------------------------------------------

_KIND_FORMAT = {"u8": "B", "u16": "H", "u32": "I", "i16": "h", "f32": "f", "u24": "3s", "i24": "3s"}
_KIND_SIZE = {"u8": 1, "u16": 2, "u32": 4, "i16": 2, "f32": 4, "u24": 3, "i24": 3}
_KIND_RANGE = {
    "u8": (0, 0xFF),
    "u16": (0, 0xFFFF),
    "u32": (0, 0xFFFFFFFF),
    "i16": (-0x8000, 0x7FFF),
    "u24": (0, 0xFFFFFF),
    "i24": (-0x800000, 0x7FFFFF),
}


@dataclass(frozen=True, slots=True)
class Field:
    """One field of a byte layout.

    Attributes
    ----------
    name : str
        Attribute name of the decoded value.
    offset : int
        Byte offset relative to the start of the layout.
    kind : str
        ``u8 u16 u24 u32 i16 i24 f32`` or ``raw`` (bytes kept as they are, e.g. reserved bytes).
    count : int
        Number of elements (a tuple when > 1); for ``raw`` the number of bytes.
    scale : float
        The wire holds ``value * scale``: decoding divides by it (1000 for millimetres, -2 for rssi).
    """

    name: str
    offset: int
    kind: str
    count: int = 1
    scale: float = 1.0

    @property
    def size(self) -> int:
        return self.count if self.kind == "raw" else _KIND_SIZE[self.kind] * self.count


class Layout:
    """A contiguous little-endian byte layout that must cover every byte from ``start`` to ``end``.

    Covering every byte (reserved ones as ``raw`` fields) is what makes ``encode(decode(b)) == b`` exact.
    Values are decoded to ``int`` (scale 1), ``float`` (scaled or float32), ``bytes`` (raw) or tuples of them.
    One exception to exactness: a float32 signalling NaN comes back as the quiet NaN of the same payload,
    because Python floats are doubles (no IMU ever sends one).
    """

    __slots__ = ("_struct", "end", "fields", "frame", "names", "start")

    def __init__(self, frame: str, start: int, fields: Sequence[Field]) -> None:
        self.frame = frame
        self.start = start
        self.fields = tuple(fields)
        fmt = "<"
        pos = start
        for f in self.fields:
            if f.offset != pos:
                raise ValueError(f"{frame}: layout field {f.name!r} at {f.offset}; expected offset {pos}")
            fmt += f"{f.count}s" if f.kind == "raw" else _KIND_FORMAT[f.kind] * f.count
            pos += f.size
        self.end = pos
        self.names = tuple(f.name for f in self.fields)
        self._struct = struct.Struct(fmt)

    @property
    def size(self) -> int:
        return self.end - self.start

    def unpack(self, data: bytes | bytearray | memoryview, base: int = 0) -> dict[str, Any]:
        """Decode the layout found at ``base + start`` of ``data`` into a name -> value dict."""
        items = self._struct.unpack_from(data, base + self.start)
        out: dict[str, Any] = {}
        i = 0
        for f in self.fields:
            if f.kind == "raw":
                out[f.name] = items[i]
                i += 1
                continue
            vals = items[i : i + f.count]
            i += f.count
            if f.kind in ("u24", "i24"):
                vals = tuple(int.from_bytes(v, "little", signed=f.kind == "i24") for v in vals)
            if f.scale != 1.0:
                vals = tuple(v / f.scale for v in vals)
            out[f.name] = vals[0] if f.count == 1 else tuple(vals)
        return out

    def pack(self, values: dict[str, Any]) -> bytes:
        """Encode a name -> value mapping; raises FrameError naming a field whose value does not fit."""
        items: list[Any] = []
        for f in self.fields:
            value = values[f.name]
            if f.kind == "raw":
                raw = bytes(value)
                if len(raw) != f.count:
                    raise FrameError(
                        f"{self.frame}: field {f.name!r} has {len(raw)} byte(s); expected exactly {f.count}"
                    )
                items.append(raw)
                continue
            vals = (value,) if f.count == 1 else tuple(value)
            if len(vals) != f.count:
                raise FrameError(
                    f"{self.frame}: field {f.name!r} has {len(vals)} value(s); expected {f.count}"
                )
            for v in vals:
                items.append(self._pack_scalar(f, v))
        return self._struct.pack(*items)

    def _pack_scalar(self, f: Field, v: Any) -> Any:
        if f.kind == "f32":
            return float(v)
        try:
            raw = round(float(v) * f.scale) if f.scale != 1.0 else int(v)
        except (TypeError, ValueError, OverflowError) as err:
            raise FrameError(f"{self.frame}: field {f.name!r} = {v!r} is not a finite number") from err
        lo, hi = _KIND_RANGE[f.kind]
        if not lo <= raw <= hi:
            unit = f" (wire value {raw} after x{f.scale:g})" if f.scale != 1.0 else ""
            raise FrameError(
                f"{self.frame}: field {f.name!r} = {v!r}{unit} does not fit {f.kind}; expected {lo}..{hi}"
            )
        if f.kind in ("u24", "i24"):
            return raw.to_bytes(3, "little", signed=f.kind == "i24")
        return raw
