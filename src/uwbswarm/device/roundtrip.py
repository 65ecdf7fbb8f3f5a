"""Emulator -> pseudo-terminal -> recorder, in one call: the device layer's self-test and the demo's source.

:func:`roundtrip` starts an emulated LinkTrack on a pseudo-terminal, records it with the same
:class:`~uwbswarm.device.recorder.Recorder` that ``uwbswarm record`` uses (pyserial on the slave path, exactly
as on a real port), waits until every byte sent has been received, and returns the capture path with what
was sent (bytes, frames, ground truth) so the caller can decode the capture and compare.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uwbswarm.arrays import FloatArray
from uwbswarm.device.emulator import DEFAULT_RATE_HZ, Emulator, SentFrame
from uwbswarm.device.recorder import Recorder, RecordResult, StopReason
from uwbswarm.device.scene import MovingScene
from uwbswarm.device.serial_port import DEFAULT_BAUD
from uwbswarm.device.sources import FrameKind, SceneSource
from uwbswarm.errors import ConfigError, DeviceError

__all__ = ["RoundtripResult", "roundtrip"]


@dataclass(frozen=True, slots=True)
class RoundtripResult:
    """What went through the pseudo-terminal.

    Attributes
    ----------
    capture : Path
        The recorded capture file.
    port : str
        The pseudo-terminal path that was recorded.
    frames_sent : tuple of SentFrame
        Every frame the emulator wrote, in order, with its bytes and true positions.
    bytes_sent, bytes_received : int
    intact : bool
        True when the capture is byte for byte the concatenation of the frames sent.
    record : RecordResult
        The recorder's result (live-decoder counts, stop reason).
    times_s : ndarray, shape (N,), seconds
        Stream time of each frame sent.
    truth_m : ndarray, shape (N, K, 3), metres
        True tag positions at each frame.
    anchors_m : ndarray, shape (8, 3), metres
        The scene's anchors.
    achieved_rate_hz : float, hertz
        Frames per second measured on the emulator's clock.
    elapsed_s : float, seconds
        Wall time of the whole round trip.
    """

    capture: Path
    port: str
    frames_sent: tuple[SentFrame, ...]
    bytes_sent: int
    bytes_received: int
    intact: bool
    record: RecordResult
    times_s: FloatArray
    truth_m: FloatArray
    anchors_m: FloatArray
    achieved_rate_hz: float
    elapsed_s: float


def roundtrip(
    duration_s: float = 2.0,
    tags: int = 4,
    seed: int = 0,
    output: str | Path = "roundtrip.bin",
    *,
    frame: FrameKind | str = FrameKind.ANCHOR,
    rate_hz: float = DEFAULT_RATE_HZ,
    noise_std_m: float = 0.05,
    baud: int = DEFAULT_BAUD,
    timeout_s: float | None = None,
) -> RoundtripResult:
    """Emulate ``duration_s`` of the moving scene, record it over a pseudo-terminal into ``output``.

    Parameters
    ----------
    duration_s : float, seconds
        Stream length; ``round(duration_s * rate_hz)`` frames are sent (at least one), in real time.
    tags : int
        Tags in the scene, 1 to 30.
    seed : int
        Seed of the range noise.
    output : Path
        Capture file to write: a new one (a capture that already holds bytes is refused, never truncated).
    frame : FrameKind or str
        ``anchor`` (ANCHOR_FRAME0), ``node2`` or ``node3``.
    rate_hz : float, hertz
    noise_std_m : float, metres
    baud : int
        Baud rate the recorder asks for (a pseudo-terminal ignores it).
    timeout_s : float or None, seconds
        Give up after this long; default ``duration_s + 10``.

    Returns
    -------
    RoundtripResult

    Raises
    ------
    DeviceError
        The pseudo-terminal could not be opened, or the bytes did not all arrive in time.
    """
    if not duration_s > 0:
        raise ConfigError(f"roundtrip duration is {duration_s} s; expected > 0")
    count = max(1, round(duration_s * rate_hz))
    limit = duration_s + 10.0 if timeout_s is None else timeout_s
    start = time.monotonic()
    scene = MovingScene(n_tags=tags, noise_std_m=noise_std_m)
    emu = Emulator(SceneSource(scene, np.random.default_rng(seed), kind=frame, rate_hz=rate_hz), count=count)
    anchors = np.array(scene.anchors_m)
    emu.start()
    try:
        rec = Recorder(emu.path, output, baud)
        rec.open()
        try:
            # Read until the emulator has finished and everything it wrote is in the capture.
            while not (emu.finished and rec.bytes_in >= emu.bytes_sent):
                if time.monotonic() - start > limit:
                    raise DeviceError(
                        f"roundtrip on {emu.path}: received {rec.bytes_in} of {emu.bytes_sent} byte(s) "
                        f"after {limit:.1f} s"
                    )
                rec.poll()
            emu.wait(0)  # re-raises an emulator thread error, if any
        finally:
            rec.close()
        summary = rec.summary(whole_run=True)
        result = RecordResult(
            output=rec.output,
            port=emu.path,
            baud=baud,
            bytes_written=rec.bytes_in,
            stop_reason=StopReason.STOPPED,
            summary=summary,
            truncated_tail_bytes=rec.pending_tail(),
        )
    finally:
        emu.stop()
    sent = tuple(emu.frames_sent)
    times, truth = emu.truth()
    intact = Path(output).read_bytes() == b"".join(f.data for f in sent)
    return RoundtripResult(
        capture=Path(output),
        port=result.port,
        frames_sent=sent,
        bytes_sent=emu.bytes_sent,
        bytes_received=result.bytes_written,
        intact=intact,
        record=result,
        times_s=times,
        truth_m=truth,
        anchors_m=anchors,
        achieved_rate_hz=emu.achieved_rate_hz(),
        elapsed_s=time.monotonic() - start,
    )
