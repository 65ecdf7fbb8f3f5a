"""One entry point for every NLink frame type: :func:`decode_frame` and :func:`encode_frame`.

:func:`decode_frame` reads the header pair at the given offset, picks the frame class of :data:`FRAME_CLASSES`
and lets it decode and verify the frame. Every class also has ``decode(data, offset=0)`` and ``encode()``.
"""

from __future__ import annotations

from typing import TypeAlias

from uwbswarm.protocol.linktrack import AnchorFrame0, TagFrame0
from uwbswarm.protocol.node import NodeFrame0, NodeFrame1, NodeFrame2, NodeFrame3
from uwbswarm.protocol.node_ext import AoaNodeFrame0, NodeFrame4, NodeFrame5, NodeFrame6
from uwbswarm.protocol.system import ErrorFrame0, SettingFrame0, SystemCommonFrame0
from uwbswarm.protocol.wire import FrameType, frame_type_at

__all__ = ["FRAME_CLASSES", "Frame", "decode_frame", "encode_frame", "frame_length"]

#: Any decoded NLink frame.
Frame: TypeAlias = (
    AnchorFrame0
    | TagFrame0
    | NodeFrame0
    | NodeFrame1
    | NodeFrame2
    | NodeFrame3
    | NodeFrame4
    | AoaNodeFrame0
    | NodeFrame5
    | NodeFrame6
    | SettingFrame0
    | ErrorFrame0
    | SystemCommonFrame0
)

#: The frame class of each frame type.
FRAME_CLASSES: dict[FrameType, type[Frame]] = {
    cls.FRAME_TYPE: cls
    for cls in (
        AnchorFrame0,
        TagFrame0,
        NodeFrame0,
        NodeFrame1,
        NodeFrame2,
        NodeFrame3,
        NodeFrame4,
        AoaNodeFrame0,
        NodeFrame5,
        NodeFrame6,
        SettingFrame0,
        ErrorFrame0,
        SystemCommonFrame0,
    )
}


def decode_frame(data: bytes | bytearray | memoryview, offset: int = 0) -> Frame:
    """Decode the NLink frame that starts at ``offset`` of ``data`` (trailing bytes are ignored).

    Parameters
    ----------
    data : bytes-like
        Bytes holding at least one whole frame from ``offset``.
    offset : int
        Index of the frame's header byte.

    Returns
    -------
    Frame
        The frame dataclass of the type named by the header pair.

    Raises
    ------
    FrameError
        Unknown header, bad length, truncation or a failed check; the message names the offset, the field and
        the values found and expected.
    """
    return FRAME_CLASSES[frame_type_at(data, offset)].decode(data, offset)


def encode_frame(frame: Frame) -> bytes:
    """The wire bytes of ``frame`` (as ``frame.encode()``); FrameError names a field that does not fit."""
    return frame.encode()


def frame_length(frame: Frame) -> int:
    """Total length of the encoded frame in bytes."""
    return len(frame.encode())
