"""Cutting a capture into its verified frames, keeping each frame's original bytes.

The stream decoder finds the frames (resynchronising over garbage and broken frames) and reports where each
one starts; the bytes are then cut from the capture itself rather than re-encoded, so a replay is exact
even for frames whose reserved bytes or rounding would not survive a decode-encode trip.
"""

from __future__ import annotations

from dataclasses import dataclass

from uwbswarm.protocol.frames import Frame
from uwbswarm.protocol.stream import decode_stream
from uwbswarm.protocol.wire import frame_bytes

__all__ = ["CapturedFrame", "split_frames"]


@dataclass(frozen=True, slots=True)
class CapturedFrame:
    """One verified frame of a capture.

    Attributes
    ----------
    offset : int
        Byte offset of its header in the capture.
    data : bytes
        Its bytes, exactly as in the capture.
    frame : Frame
        The decoded frame.
    local_time_ms : int or None
        The frame's ``local_time`` clock, milliseconds, when it has one.
    """

    offset: int
    data: bytes
    frame: Frame
    local_time_ms: int | None


def split_frames(data: bytes | bytearray | memoryview) -> list[CapturedFrame]:
    """Every verified frame of ``data`` in order, with its offset and original bytes.

    The ANCHOR_FRAME0 plausibility checks are off: a replay sends what the device sent, and the reader on
    the other side screens it as it would the device's own bytes.
    """
    result = decode_stream(data, checks=None)
    out: list[CapturedFrame] = []
    for offset, frame in zip(result.offsets, result.frames, strict=True):
        raw = frame_bytes(data, offset, frame.FRAME_TYPE)
        local = getattr(frame, "local_time_ms", None)
        out.append(CapturedFrame(offset, raw, frame, local if isinstance(local, int) else None))
    return out
