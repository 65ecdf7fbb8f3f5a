"""uwbswarm.device: serial acquisition, the recorder, and the pseudo-terminal LinkTrack emulator.

- :func:`record` / :class:`Recorder`: a serial port (or pseudo-terminal, or pyserial URL) into a raw capture,
  flushed as it arrives, decoded live;
- :class:`Emulator`: an emulated LinkTrack on a pseudo-terminal, streaming the built-in
  :class:`MovingScene` (ANCHOR_FRAME0, NODE_FRAME2 or NODE_FRAME3) or replaying a capture byte for byte;
- :func:`roundtrip`: emulator -> pseudo-terminal -> recorder in one call (the demo's source);
- :func:`open_serial`: a port opened exclusively, with one clear :class:`~uwbswarm.errors.DeviceError` line
  when it is missing, busy or forbidden.
"""

from __future__ import annotations

from uwbswarm.device.emulator import DEFAULT_RATE_HZ, Emulator, SentFrame
from uwbswarm.device.framing import CapturedFrame, split_frames
from uwbswarm.device.pseudo_terminal import PseudoTerminal
from uwbswarm.device.recorder import Recorder, RecordResult, RecordSummary, StopReason, record
from uwbswarm.device.roundtrip import RoundtripResult, roundtrip
from uwbswarm.device.scene import MAX_TAGS, ZHANG_OUTDOOR_ANCHORS_M, MovingScene
from uwbswarm.device.serial_port import DEFAULT_BAUD, open_serial
from uwbswarm.device.sources import FrameKind, FrameSource, Pacing, ReplaySource, SceneSource, SourceFrame

__all__ = [
    "DEFAULT_BAUD",
    "DEFAULT_RATE_HZ",
    "MAX_TAGS",
    "ZHANG_OUTDOOR_ANCHORS_M",
    "CapturedFrame",
    "Emulator",
    "FrameKind",
    "FrameSource",
    "MovingScene",
    "Pacing",
    "PseudoTerminal",
    "RecordResult",
    "RecordSummary",
    "Recorder",
    "ReplaySource",
    "RoundtripResult",
    "SceneSource",
    "SentFrame",
    "SourceFrame",
    "StopReason",
    "open_serial",
    "record",
    "roundtrip",
    "split_frames",
]
