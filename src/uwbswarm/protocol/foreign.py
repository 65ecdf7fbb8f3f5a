"""Frames of other Nooploop products, recognised by header and check but not decoded.

A LinkTrack capture may hold frames of the vendor's other sensors that share the NLink framing (a TOFSense
laser range finder on the same hub, an IOT module, a capture made from the wrong device). uwbswarm does not
decode them, but it must not report their bytes as nothing: the stream decoder finds them by header pair,
checks their length and sum exactly as it does for LinkTrack frames, consumes them and counts them as
known-but-unsupported (:attr:`~uwbswarm.protocol.stream.StreamStats.unsupported_by_type`).

=================  ===========  ==================================================  =====
frame              header mark  length                                              check
=================  ===========  ==================================================  =====
TOFSENSE_FRAME0    57 00        16 fixed                                            sum
TOFSENSE_M_FRAME0  57 01        9 + 6 x pixel_count + 7, pixel_count (byte 8) in    sum
                                {16, 64}: 112 or 400
IOT_FRAME0         6A 00        u16 at byte 2 (header and check included), fixed    sum
                                part 14, node blocks of 14 bytes + user data (<= 15)
=================  ===========  ==================================================  =====
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["FOREIGN_SPECS", "ForeignSpec", "foreign_length"]


@dataclass(frozen=True, slots=True)
class ForeignSpec:
    """How to find a frame of another Nooploop product in a stream.

    Attributes
    ----------
    name : str
        The vendor's frame name (``TOFSENSE_M_FRAME0``).
    product : str
        The product that emits it.
    code : int
        ``header << 8 | function mark``.
    fixed_length : int or None
        Total length for fixed-length frames; None when it is read from the frame.
    min_length, max_length : int
        Bounds of the total length, bytes.
    pixel_offset : int or None
        TOFSense-M: the byte holding the pixel count that sets the length (None: a u16 length at byte 2).
    pixel_counts : tuple of int
        TOFSense-M: the pixel counts a sensor can report.
    """

    name: str
    product: str
    code: int
    fixed_length: int | None
    min_length: int
    max_length: int
    pixel_offset: int | None = None
    pixel_counts: tuple[int, ...] = ()


# IOT_FRAME0 node block: uid u32, dis int24, two int16 angles, fp/rx rssi, one byte whose low 4 bits are the
# user-data length, then up to 15 user bytes; the node count is one byte.
_IOT_BLOCK_MAX = 4 + 3 + 2 + 2 + 1 + 1 + 1 + 15

#: The recognised frames of other products, by header code.
FOREIGN_SPECS: dict[int, ForeignSpec] = {
    s.code: s
    for s in (
        ForeignSpec("TOFSENSE_FRAME0", "TOFSense", 0x5700, 16, 16, 16),
        ForeignSpec(
            "TOFSENSE_M_FRAME0", "TOFSense-M", 0x5701, None, 9 + 6 * 16 + 7, 9 + 6 * 64 + 7, 8, (16, 64)
        ),
        ForeignSpec("IOT_FRAME0", "IOT", 0x6A00, None, 14 + 1, 14 + 255 * _IOT_BLOCK_MAX + 1),
    )
}


def foreign_length(data: bytes | bytearray | memoryview, offset: int, spec: ForeignSpec) -> int:
    """Total length of the ``spec`` frame starting at ``offset``.

    Returns
    -------
    int
        The length in bytes; 0 when too few bytes are there yet to tell; -1 when the length (or pixel
        count) is outside the frame's bounds, so the header is not a frame start.
    """
    if spec.fixed_length is not None:
        return spec.fixed_length
    avail = len(data) - offset
    if spec.pixel_offset is not None:
        if avail <= spec.pixel_offset:
            return 0
        pixels = data[offset + spec.pixel_offset]
        return 9 + 6 * pixels + 7 if pixels in spec.pixel_counts else -1
    if avail < 4:
        return 0
    length = data[offset + 2] | data[offset + 3] << 8
    return length if spec.min_length <= length <= spec.max_length else -1
