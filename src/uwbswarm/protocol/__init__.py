"""uwbswarm.protocol: NLink (Nooploop LinkTrack) frames, stream resynchronisation, bulk decoding, captures.

The frame classes keep the vendor's names so they map to the NLink manual; values are in SI units (metres,
volts, radians, dB) except the node clocks, which stay integer milliseconds as on the wire.

- :func:`decode_frame`, :func:`encode_frame` and one frozen dataclass per frame type;
- :class:`StreamDecoder` for bytes arriving in chunks of any size (serial port, file), with the
  ANCHOR_FRAME0 plausibility checks of :mod:`uwbswarm.protocol.plausibility` (:class:`AnchorChecks`) and
  the other Nooploop products' frames of :mod:`uwbswarm.protocol.foreign` counted as unsupported;
- :mod:`uwbswarm.protocol.ranges`, the one place where frames become ranges (the range contract's rows;
  :mod:`uwbswarm.protocol.view` for how ANCHOR_FRAME0 blocks map to tags);
- :mod:`uwbswarm.protocol.bulk` for a whole capture at once into numpy arrays and range rows;
- :mod:`uwbswarm.protocol.capture` for raw ``.bin`` captures and the Zhang 2025 hex ``.mat`` files.
"""

from __future__ import annotations

from uwbswarm.protocol.capture import bytes_to_hex_chars, hex_chars_to_bytes, read_capture
from uwbswarm.protocol.frames import FRAME_CLASSES, Frame, decode_frame, encode_frame
from uwbswarm.protocol.linktrack import AnchorFrame0, AnchorTag, TagFrame0
from uwbswarm.protocol.node import (
    NodeData,
    NodeFrame0,
    NodeFrame1,
    NodeFrame2,
    NodeFrame3,
    NodePosition,
    NodeRange,
)
from uwbswarm.protocol.node_ext import (
    AnchorRange,
    AoaNode,
    AoaNodeFrame0,
    NodeFrame4,
    NodeFrame5,
    NodeFrame6,
    TagRanges,
)
from uwbswarm.protocol.plausibility import AnchorChecks
from uwbswarm.protocol.stream import StreamDecoder, StreamStats, decode_stream
from uwbswarm.protocol.system import ErrorFrame0, SettingFrame0, SystemCommonFrame0
from uwbswarm.protocol.wire import SPECS, FrameSpec, FrameType, Role

__all__ = [
    "FRAME_CLASSES",
    "SPECS",
    "AnchorChecks",
    "AnchorFrame0",
    "AnchorRange",
    "AnchorTag",
    "AoaNode",
    "AoaNodeFrame0",
    "ErrorFrame0",
    "Frame",
    "FrameSpec",
    "FrameType",
    "NodeData",
    "NodeFrame0",
    "NodeFrame1",
    "NodeFrame2",
    "NodeFrame3",
    "NodeFrame4",
    "NodeFrame5",
    "NodeFrame6",
    "NodePosition",
    "NodeRange",
    "Role",
    "SettingFrame0",
    "StreamDecoder",
    "StreamStats",
    "SystemCommonFrame0",
    "TagFrame0",
    "TagRanges",
    "bytes_to_hex_chars",
    "decode_frame",
    "decode_stream",
    "encode_frame",
    "hex_chars_to_bytes",
    "read_capture",
]
