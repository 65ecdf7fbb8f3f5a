"""The few protocol calls the dataset reader and writer need, in one place (hex chars <-> bytes, frames).

The dataset keeps only ANCHOR_FRAME0s. The reader takes the tag blocks **by position** (UAV u is block u-1
even when the block's id byte is 0xFF, which an NLink parser would drop), so it uses the protocol's positional
views rather than the vendor-style compacted block list.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from uwbswarm.errors import DatasetError, FrameError
from uwbswarm.protocol.bulk import decode_anchor_frames
from uwbswarm.protocol.capture import bytes_to_hex_chars, hex_chars_to_bytes
from uwbswarm.protocol.linktrack import AnchorFrame0

__all__ = ["bytes_to_chars", "chars_to_bytes", "decode_stream", "encode_positional", "positional_dis_cm"]


def chars_to_bytes(chars: npt.NDArray[np.generic], where: str) -> bytes:
    """MATLAB char (N, 2) hex rows to N bytes; DatasetError naming ``where`` and the row on a bad digit."""
    try:
        return hex_chars_to_bytes(chars, source=where)
    except FrameError as err:
        raise DatasetError(str(err)) from err


def bytes_to_chars(data: bytes) -> npt.NDArray[np.str_]:
    """N bytes to a MATLAB char (N, 2) array of upper-case hex digits, as ``dec2hex(bytes, 2)`` gives."""
    chars = np.asarray(bytes_to_hex_chars(data))
    if chars.ndim == 1:
        chars = np.ascontiguousarray(chars.astype("<U2")).view("<U1").reshape(-1, 2)
    return chars


def decode_stream(
    data: bytes,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.uint16], npt.NDArray[np.int64]]:
    """Every complete ANCHOR_FRAME0 in a byte stream.

    Returns
    -------
    offsets : (n,) int64
        Byte offset of each frame.
    dis_cm : (n, 30, 8) uint16, cm
        dis0..dis7 of blocks 0..29, by position.
    local_time_ms : (n,) int64, ms
    """
    frames = decode_anchor_frames(data)
    return (
        np.asarray(frames.offsets, dtype=np.int64),
        np.ascontiguousarray(frames.dis_cm, dtype=np.uint16),
        np.asarray(frames.local_time_ms, dtype=np.int64),
    )


def positional_dis_cm(frame: bytes) -> npt.NDArray[np.uint16]:
    """(30, 8) uint16 cm: the dis fields of each block of one frame, by position."""
    return np.asarray(AnchorFrame0.decode(frame).positional_distances_cm(), dtype=np.uint16)


def encode_positional(dis_cm: npt.NDArray[np.uint16]) -> bytes:
    """One ANCHOR_FRAME0 with UAV u's ranges (``dis_cm[u-1]``, 8 values in cm) in block u-1."""
    return AnchorFrame0.from_ranges(np.asarray(dis_cm, dtype=np.float64) / 100.0).encode()
