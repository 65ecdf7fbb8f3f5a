"""Frame sources for the emulator: the built-in moving scene, and replay of a capture.

A source yields :class:`SourceFrame` items (stream time, wire bytes, optional truth) in order; the emulator
does the pacing and the writing.

* :class:`SceneSource` encodes the noisy ranges of a :class:`~uwbswarm.device.scene.MovingScene` as the
  frame an anchor/console (``ANCHOR_FRAME0``: every tag to A0..A7, centimetres) or a tag (``NODE_FRAME2`` or
  ``NODE_FRAME3``: that tag to A0..A7, millimetres) would emit, frame ``i`` at ``t = i / rate``, with the
  frames' local and system clocks counting the same milliseconds.
* :class:`ReplaySource` cuts a capture into its verified frames (with the stream decoder, so garbage and
  broken frames are left out) and yields each frame's original bytes, at a fixed rate or on the capture's
  own ``local_time`` clock.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from uwbswarm.arrays import FloatArray
from uwbswarm.choice import Choice
from uwbswarm.device.framing import split_frames
from uwbswarm.device.scene import MovingScene
from uwbswarm.errors import ConfigError
from uwbswarm.protocol.capture import check_frame_share, read_capture
from uwbswarm.protocol.frames import encode_frame
from uwbswarm.protocol.linktrack import AnchorFrame0
from uwbswarm.protocol.node import NodeFrame2, NodeFrame3
from uwbswarm.protocol.system import INVALID_ANCHOR_M, SettingFrame0
from uwbswarm.protocol.wire import Role

__all__ = ["FrameKind", "FrameSource", "Pacing", "ReplaySource", "SceneSource", "SourceFrame"]

# Clock offset of the emulated system_time against local_time (a console's network clock starts earlier).
_SYSTEM_CLOCK_OFFSET_MS = 123_456
# Largest replayed gap between two frames' local_time before falling back to the fixed rate (seconds):
# a jump this big is a clock wrap or a capture spliced from several sessions, not a pause worth replaying.
_MAX_REPLAY_GAP_S = 5.0


class FrameKind(Choice):
    """Which frame the emulated module emits."""

    __label__ = "frame kind"

    ANCHOR = "anchor"  # LINKTRACK_ANCHOR_FRAME0, as a console/anchor: all tags
    NODE2 = "node2"  # LINKTRACK_NODE_FRAME2, as tag 0
    NODE3 = "node3"  # LINKTRACK_NODE_FRAME3, as tag 0


class Pacing(Choice):
    """How a replay spaces its frames."""

    __label__ = "pacing"

    RATE = "rate"  # a fixed rate
    LOCAL_TIME = "local-time"  # the frames' own local_time clock


@dataclass(frozen=True, slots=True)
class SourceFrame:
    """One frame from a source.

    Attributes
    ----------
    time_s : float, seconds
        Stream time the frame is due at.
    data : bytes
        The wire bytes.
    truth_m : ndarray, shape (K, 3), metres, or None
        True tag positions at ``time_s``, when the source knows them.
    """

    time_s: float
    data: bytes
    truth_m: FloatArray | None = None


class FrameSource(Protocol):
    """Anything that yields the frames of an emulated stream."""

    def frames(self) -> Iterator[SourceFrame]:
        """The frames in stream order (may be endless)."""
        ...


def _check_rate(rate_hz: float) -> float:
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ConfigError(f"emulator rate is {rate_hz} Hz; expected a positive frame rate")
    return float(rate_hz)


class SceneSource:
    """Endless frames of a moving scene.

    Parameters
    ----------
    scene : MovingScene
        Must have 8 anchors (A0..A7 of the frames).
    rng : numpy.random.Generator
        Range noise.
    kind : FrameKind or str
        ``anchor`` (ANCHOR_FRAME0 with all K tags), ``node2`` or ``node3`` (the frames of tag ``tag_index``).
    rate_hz : float, hertz
    tag_index : int
        The tag that emits NODE frames (its node id is ``tag_index``).
    settings_every : int or None
        ANCHOR_FRAME0 streams only: put a SETTING_FRAME0 carrying the scene's anchors (A0..A7, which the
        range tables and ``uwbswarm live`` number 1..8) in front of frame 0 and of every ``settings_every``-th
        frame after it, as a module does when asked for its configuration, so that a reader can take the
        anchor positions from the stream. The setting travels in the same :class:`SourceFrame` as the
        ranging frame it precedes (frame counts and rates stay those of the ranging frames). None: never.
    """

    def __init__(
        self,
        scene: MovingScene,
        rng: np.random.Generator,
        *,
        kind: FrameKind | str = FrameKind.ANCHOR,
        rate_hz: float = 50.0,
        tag_index: int = 0,
        settings_every: int | None = None,
    ) -> None:
        if scene.n_anchors != 8:
            raise ConfigError(
                f"scene has {scene.n_anchors} anchors; LinkTrack frames carry exactly 8 (A0..A7)"
            )
        if not 0 <= tag_index < scene.n_tags:
            raise ConfigError(f"tag_index is {tag_index}; the scene has tags 0..{scene.n_tags - 1}")
        self.scene = scene
        self.rng = rng
        self.kind = FrameKind.parse(kind)
        self.rate_hz = _check_rate(rate_hz)
        self.tag_index = tag_index
        if settings_every is not None and settings_every < 1:
            raise ConfigError(f"settings_every is {settings_every}; expected a frame count >= 1 or None")
        # NODE frames name anchors by module id (0..7), SETTING_FRAME0 anchors are read as 1..8: announcing
        # them beside NODE frames would shift every anchor by one, so only ANCHOR_FRAME0 streams carry them.
        self.settings_every = settings_every if self.kind is FrameKind.ANCHOR else None

    def setting_frame(self) -> bytes:
        """SETTING_FRAME0 of an anchor module reporting the scene's 8 anchors (group 0; slots 9, 10 unset)."""
        xyz = [tuple(float(c) for c in a) for a in np.asarray(self.scene.anchors_m, dtype=np.float64)]
        unset = (INVALID_ANCHOR_M,) * 3
        frame = SettingFrame0(
            role=Role.ANCHOR,
            update_rate_hz=round(self.rate_hz),
            anchor_group_index=0,
            anchors_m=tuple(xyz + [unset] * (10 - len(xyz))),
        )
        return encode_frame(frame)

    def frame_at(self, t_s: float) -> SourceFrame:
        """Draw the ranges at ``t_s`` and encode them (consumes noise from the generator)."""
        ranges = self.scene.measure([t_s], self.rng)[0]  # (K, 8)
        truth = self.scene.positions([t_s])[0]  # (K, 3)
        local_ms = round(t_s * 1000.0)
        system_ms = local_ms + _SYSTEM_CLOCK_OFFSET_MS
        frame: Any
        if self.kind is FrameKind.ANCHOR:
            frame = AnchorFrame0.from_ranges(
                ranges, local_time_ms=local_ms, system_time_ms=system_ms, node_id=0, node_role=Role.ANCHOR
            )
        elif self.kind is FrameKind.NODE3:
            frame = NodeFrame3.from_ranges(
                node_id=self.tag_index,
                anchor_ids=np.arange(8),
                distances_m=ranges[self.tag_index],
                local_time_ms=local_ms,
                system_time_ms=system_ms,
            )
        else:
            frame = NodeFrame2.from_ranges(
                node_id=self.tag_index,
                anchor_ids=np.arange(8),
                distances_m=ranges[self.tag_index],
                local_time_ms=local_ms,
                system_time_ms=system_ms,
            )
        return SourceFrame(t_s, encode_frame(frame), truth)

    def frames(self) -> Iterator[SourceFrame]:
        i = 0
        setting = self.setting_frame() if self.settings_every is not None else b""
        while True:
            item = self.frame_at(i / self.rate_hz)
            if self.settings_every is not None and i % self.settings_every == 0:
                item = SourceFrame(item.time_s, setting + item.data, item.truth_m)
            yield item
            i += 1


def _read(path: Path) -> bytes:
    """The capture's bytes; a damaged compressed ``.mat`` is a DatasetError naming the file and variable."""
    try:
        return read_capture(path)
    except zlib.error as err:
        from uwbswarm.io.mat import corrupted_mat_error  # scipy and h5py only when a .mat is damaged

        raise corrupted_mat_error(path, err) from err


class ReplaySource:
    """The verified frames of a capture, original bytes, paced by rate or by their local clock.

    Parameters
    ----------
    capture : Path or bytes
        A capture file (raw binary, or any form :func:`uwbswarm.protocol.capture.read_capture` reads) or its
        bytes.
    rate_hz : float, hertz
        Fixed rate (``Pacing.RATE``), and the fallback step for frames without a usable local_time.
    pacing : Pacing or str
    loop : bool
        Start again at the first frame after the last one (the stream times keep increasing).

    Raises
    ------
    ConfigError
        The capture holds no complete frame.
    """

    def __init__(
        self,
        capture: str | Path | bytes,
        *,
        rate_hz: float = 50.0,
        pacing: Pacing | str = Pacing.RATE,
        loop: bool = False,
    ) -> None:
        self.rate_hz = _check_rate(rate_hz)
        self.pacing = Pacing.parse(pacing)
        self.loop = loop
        data = bytes(capture) if isinstance(capture, bytes | bytearray) else _read(Path(capture))
        name = "capture bytes" if isinstance(capture, bytes | bytearray) else str(capture)
        pieces = split_frames(data)
        if not pieces:
            raise ConfigError(f"{name}: no complete NLink frame in {len(data)} byte(s); nothing to replay")
        check_frame_share(name, len(data), sum(len(p.data) for p in pieces), len(pieces))
        self.frames_data: tuple[bytes, ...] = tuple(p.data for p in pieces)
        self.offsets: tuple[int, ...] = tuple(p.offset for p in pieces)
        self._steps = self._steps_s([p.local_time_ms for p in pieces])

    def _steps_s(self, local_ms: list[int | None]) -> FloatArray:
        """Gap before each frame (the first is 0), seconds."""
        step = 1.0 / self.rate_hz
        gaps = np.full(len(local_ms), step)
        gaps[0] = 0.0
        if self.pacing is Pacing.LOCAL_TIME:
            for i in range(1, len(local_ms)):
                a, b = local_ms[i - 1], local_ms[i]
                if a is not None and b is not None and 0 <= (b - a) / 1000.0 <= _MAX_REPLAY_GAP_S:
                    gaps[i] = (b - a) / 1000.0
        return gaps

    def __len__(self) -> int:
        return len(self.frames_data)

    def frames(self) -> Iterator[SourceFrame]:
        t = 0.0
        n = 0
        while True:
            for i, data in enumerate(self.frames_data):
                if n:
                    # across the loop seam the capture's clock restarts, so use the fixed step there
                    t += 1.0 / self.rate_hz if i == 0 else float(self._steps[i])
                yield SourceFrame(t, data)
                n += 1
            if not self.loop:
                return
