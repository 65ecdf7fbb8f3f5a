"""An emulated LinkTrack: frames written at the device's rate into a pseudo-terminal.

The emulator owns a :class:`~uwbswarm.device.pseudo_terminal.PseudoTerminal` and a frame source (the
built-in moving scene, :class:`~uwbswarm.device.sources.SceneSource`, or a capture replayed byte for byte,
:class:`~uwbswarm.device.sources.ReplaySource`). A background thread takes the source's frames one at a
time and writes each at its due time, so a reader sees the same byte stream a LinkTrack on a USB serial
port would produce: ``uwbswarm record /dev/pts/N`` works exactly as with ``/dev/ttyUSB0``.

Pacing and readers:

* The stream clock only runs while a reader has the port open. Before the first reader (and after a reader
  leaves) the emulator waits; when a reader arrives it lets ``settle_s`` pass first, because pyserial
  flushes the input queue just after opening and a frame written in that instant could be cut in half.
  Frames are therefore never lost in the kernel buffer, and every frame listed in :attr:`Emulator.frames_sent`
  was handed to the pseudo-terminal in full.
* Frame ``i`` of a paced source is due ``t_i`` seconds after the stream started (``i / rate`` or, when
  replaying by local time, the capture's own clock); a late frame is written at once and the schedule is
  kept, so the long-run rate is exact.
* The stream ends after ``count`` frames, after ``duration_s`` of stream time, or when the source runs out.
  The thread then waits (up to ``drain_timeout_s``) until the reader has taken every byte, and marks the
  emulator finished; the pseudo-terminal stays open until :meth:`Emulator.stop`.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uwbswarm.arrays import FloatArray
from uwbswarm.device.pseudo_terminal import PseudoTerminal
from uwbswarm.device.scene import MovingScene
from uwbswarm.device.sources import FrameKind, FrameSource, Pacing, ReplaySource, SceneSource, SourceFrame
from uwbswarm.errors import ConfigError, DeviceError

__all__ = ["DEFAULT_RATE_HZ", "Emulator", "SentFrame"]

log = logging.getLogger(__name__)

#: LinkTrack's usual output rate for ANCHOR_FRAME0, hertz.
DEFAULT_RATE_HZ = 50.0


@dataclass(frozen=True, slots=True)
class SentFrame:
    """One frame the emulator wrote in full.

    Attributes
    ----------
    index : int
        Position in the emitted stream, from 0.
    time_s : float, seconds
        Stream time the frame was due at (0 for the first frame).
    data : bytes
        The exact bytes written.
    truth_m : ndarray, shape (K, 3), metres, or None
        True tag positions at ``time_s`` (scene frames); None for replayed frames.
    sent_at_s : float, seconds
        Wall-clock time the write finished, on the :func:`time.monotonic` clock.
    """

    index: int
    time_s: float
    data: bytes
    truth_m: FloatArray | None = None
    sent_at_s: float = 0.0


class Emulator:
    """A LinkTrack on a pseudo-terminal, streaming from ``source`` in a background thread.

    Parameters
    ----------
    source : FrameSource
        Where the frames come from (:class:`SceneSource`, :class:`ReplaySource`).
    count : int or None
        Stop after this many frames.
    duration_s : float or None, seconds
        Stop at this much stream time (frames due before it are sent).
    settle_s : float, seconds
        Pause between a reader opening the port and the first byte (see the module notes).
    drain_timeout_s : float, seconds
        Longest wait for the reader to take the last bytes once the stream has ended.

    Examples
    --------
    >>> with Emulator.from_scene(tags=4, seed=0, count=100) as emu:  # doctest: +SKIP
    ...     print(emu.path)            # hand this to uwbswarm record / pyserial
    ...     emu.wait(timeout_s=10)
    """

    def __init__(
        self,
        source: FrameSource,
        *,
        count: int | None = None,
        duration_s: float | None = None,
        settle_s: float = 0.1,
        drain_timeout_s: float = 2.0,
    ) -> None:
        if count is not None and count < 0:
            raise ConfigError(f"emulator count is {count}; expected a number of frames >= 0")
        if duration_s is not None and not duration_s > 0:
            raise ConfigError(f"emulator duration is {duration_s} s; expected > 0")
        self.source = source
        self.count = count
        self.duration_s = duration_s
        self.settle_s = settle_s
        self.drain_timeout_s = drain_timeout_s
        self._pty: PseudoTerminal | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._finished = threading.Event()
        self._lock = threading.Lock()
        self._sent: list[SentFrame] = []
        self._bytes_sent = 0
        self._partial = 0
        self._error: BaseException | None = None

    # --- construction helpers ---------------------------------------------------------------------------

    @classmethod
    def from_scene(
        cls,
        *,
        frame: FrameKind | str = FrameKind.ANCHOR,
        tags: int = 4,
        seed: int = 0,
        rate_hz: float = DEFAULT_RATE_HZ,
        noise_std_m: float = 0.05,
        count: int | None = None,
        duration_s: float | None = None,
        settle_s: float = 0.1,
        settings_every_s: float | None = None,
    ) -> Emulator:
        """An emulator of the built-in moving scene (``tags`` tags among the Zhang outdoor anchors).

        The noise comes from ``numpy.random.default_rng(seed)``. With ``settings_every_s`` an ANCHOR_FRAME0
        stream also carries a SETTING_FRAME0 with the anchors at its start and about that often (s) after
        (see :class:`~uwbswarm.device.sources.SceneSource`).
        """
        scene = MovingScene(n_tags=tags, noise_std_m=noise_std_m)
        every = None if settings_every_s is None else max(1, round(settings_every_s * rate_hz))
        source = SceneSource(
            scene, np.random.default_rng(seed), kind=frame, rate_hz=rate_hz, settings_every=every
        )
        return cls(source, count=count, duration_s=duration_s, settle_s=settle_s)

    @classmethod
    def from_capture(
        cls,
        capture: str | Path | bytes,
        *,
        rate_hz: float = DEFAULT_RATE_HZ,
        pacing: Pacing | str = Pacing.RATE,
        loop: bool = False,
        count: int | None = None,
        duration_s: float | None = None,
        settle_s: float = 0.1,
    ) -> Emulator:
        """An emulator replaying the frames of a capture file (or its bytes), byte for byte."""
        source = ReplaySource(capture, rate_hz=rate_hz, pacing=pacing, loop=loop)
        return cls(source, count=count, duration_s=duration_s, settle_s=settle_s)

    # --- life cycle ---------------------------------------------------------------------------------------

    def start(self) -> Emulator:
        """Open the pseudo-terminal and start streaming in a daemon thread; return self."""
        if self._thread is not None:
            raise DeviceError("emulator already started")
        self._pty = PseudoTerminal()
        self._thread = threading.Thread(target=self._run, name=f"linktrack-emulator {self._pty.path}")
        self._thread.daemon = True
        self._thread.start()
        return self

    @property
    def path(self) -> str:
        """Slave path of the pseudo-terminal (available after :meth:`start`)."""
        if self._pty is None:
            raise DeviceError("emulator not started; call start() first")
        return self._pty.path

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait until the stream has ended and drained; return False on timeout. Re-raises a thread error."""
        done = self._finished.wait(timeout_s)
        self._raise_error()
        return done

    @property
    def finished(self) -> bool:
        """True once the stream has ended (count, duration or end of source) and drained."""
        return self._finished.is_set()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the thread and close the pseudo-terminal (readers then see end of file)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        if self._pty is not None:
            self._pty.close()
        self._raise_error()

    def __enter__(self) -> Emulator:
        return self.start() if self._thread is None else self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _raise_error(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            if isinstance(err, DeviceError):
                raise err
            raise DeviceError(f"emulator thread failed: {err}") from err

    # --- what was sent -----------------------------------------------------------------------------------

    @property
    def frames_sent(self) -> list[SentFrame]:
        """A copy of the frames written in full so far, in order."""
        with self._lock:
            return list(self._sent)

    @property
    def frames_count(self) -> int:
        """Number of frames written in full."""
        with self._lock:
            return len(self._sent)

    @property
    def bytes_sent(self) -> int:
        """Bytes written, including any partial frame cut short by a reader leaving."""
        with self._lock:
            return self._bytes_sent

    @property
    def partial_frames(self) -> int:
        """Frames cut short because the reader left while the kernel buffer was full."""
        with self._lock:
            return self._partial

    def sent_bytes(self) -> bytes:
        """The concatenation of every frame written in full."""
        with self._lock:
            return b"".join(f.data for f in self._sent)

    def truth(self) -> tuple[FloatArray, FloatArray]:
        """Ground truth of the frames sent from a scene.

        Returns
        -------
        times_s : ndarray, shape (N,), seconds
        positions_m : ndarray, shape (N, K, 3), metres
            Empty (0, 0, 3) when the source has no truth (a replay).
        """
        with self._lock:
            rows = [f for f in self._sent if f.truth_m is not None]
        if not rows:
            return np.zeros(0), np.zeros((0, 0, 3))
        times = np.array([f.time_s for f in rows])
        pos = np.stack([f.truth_m for f in rows if f.truth_m is not None])
        return times, pos

    # --- the thread ------------------------------------------------------------------------------------

    def _run(self) -> None:
        assert self._pty is not None  # set by start() before the thread exists
        try:
            self._stream(self._pty, self.source.frames())
            if not self._stop.is_set():
                self._drain(self._pty)
        except BaseException as err:  # reported to the owner through wait()/stop()
            log.debug("emulator thread failed", exc_info=True)
            self._error = err
        finally:
            self._finished.set()

    def _stream(self, pty: PseudoTerminal, frames: Iterator[SourceFrame]) -> None:
        index = 0
        # wall-clock anchor: stream time t is due at wall_anchor + (t - stream_anchor)
        wall_anchor = stream_anchor = 0.0
        listening = False
        for item in frames:
            if self.count is not None and index >= self.count:
                return
            if self.duration_s is not None and item.time_s >= self.duration_s:
                return
            if not listening or not pty.has_reader():
                if listening:
                    pty.discard()  # the reader left: drop the stale bytes it did not take
                if not pty.wait_for_reader(None, self._stop) or self._stop.wait(self.settle_s):
                    return
                listening = True
                wall_anchor, stream_anchor = time.monotonic(), item.time_s
            delay = wall_anchor + (item.time_s - stream_anchor) - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                return
            written = pty.write(item.data, self._stop)
            with self._lock:
                self._bytes_sent += written
                if written == len(item.data):
                    self._sent.append(
                        SentFrame(index, item.time_s, item.data, item.truth_m, time.monotonic())
                    )
                    index += 1
                else:
                    self._partial += 1
            if self._stop.is_set():
                return

    def _drain(self, pty: PseudoTerminal) -> None:
        """Wait until the reader has taken every byte (two quiet checks in a row) or the timeout."""
        deadline = time.monotonic() + self.drain_timeout_s
        quiet = 0
        while quiet < 2 and time.monotonic() < deadline and not self._stop.is_set():
            quiet = quiet + 1 if pty.pending() == 0 else 0
            self._stop.wait(0.02)

    def achieved_rate_hz(self) -> float:
        """Frames per second on the wall clock, first to last frame written (NaN before two frames).

        Includes any time the stream spent paused without a reader.
        """
        with self._lock:
            if len(self._sent) < 2:
                return float("nan")
            span = self._sent[-1].sent_at_s - self._sent[0].sent_at_s
        return (len(self._sent) - 1) / span if span > 0 else float("nan")
