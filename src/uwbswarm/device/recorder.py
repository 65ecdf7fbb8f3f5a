"""Record a LinkTrack serial stream to a raw capture file while decoding it live.

The capture holds the bytes exactly as the port delivered them: nothing is dropped, re-framed or re-encoded,
so it can be decoded later with every diagnostic intact (``uwbswarm decode``). Each chunk is written to the
file as soon as it is read, through an unbuffered file object, so the bytes are in the operating system's
hands before the next read: a recorder killed at any moment (even by ``SIGKILL``) leaves a capture with every
complete frame it received and at most one partial frame at the end. An existing capture is never
truncated: a recorder refuses a file that already holds bytes unless asked to append to it.

A :class:`~uwbswarm.protocol.StreamDecoder` runs over the same bytes to keep the live summary: frames per
type and their rates, tags and anchors seen, bytes skipped and failed checks. Tags and anchors are the ids of
the range rows :func:`~uwbswarm.protocol.ranges.ranges_from_frames` makes of the frames in the vendor view
(a device's stream: :mod:`uwbswarm.protocol.view`), so they are the ids ``uwbswarm decode`` writes for the
capture: anchors A0..A7 of an ANCHOR_FRAME0 are 1..8, a tag is its block's id byte.

:class:`Recorder` is the step-by-step form (open, :meth:`Recorder.poll` repeatedly, close), for callers that
run their own loop; :func:`record` is the whole loop with a duration, a stop event, Ctrl-C and a periodic
callback.
"""

from __future__ import annotations

import enum
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import serial

from uwbswarm.device.serial_port import DEFAULT_BAUD, open_serial
from uwbswarm.errors import ConfigError, DeviceError
from uwbswarm.io.outputs import check_stream_output
from uwbswarm.protocol import Frame, StreamDecoder
from uwbswarm.protocol.ranges import ranges_from_frames
from uwbswarm.protocol.view import View

__all__ = ["RecordResult", "RecordSummary", "Recorder", "StopReason", "record"]

log = logging.getLogger(__name__)

# Largest single read; a 921600-baud line delivers about 92 kB/s, so this is well under a second of data.
_MAX_CHUNK = 65536


class StopReason(enum.StrEnum):
    """Why a recording ended."""

    DURATION = "duration"
    INTERRUPTED = "interrupted"
    STOPPED = "stopped"
    DISCONNECTED = "disconnected"


@dataclass(frozen=True, slots=True)
class RecordSummary:
    """What the recorder has seen so far.

    Attributes
    ----------
    port : str
    elapsed_s : float, seconds
        Time since the port was opened.
    bytes_in : int
        Bytes read from the port (and written to the capture).
    frames_by_type : dict of str to int
        Complete, verified frames per frame type name (``ANCHOR_FRAME0``...).
    rates_hz : dict of str to float, frames per second
        Frames per type over the last update interval; in a final summary, over the span from the first
        to the last frame of that type.
    tags_seen, anchors_seen : tuple of int
        Sorted ``tag_id`` (and inter-node ``node_a``/``node_b``) and ``anchor_id`` values of the range rows
        (module notes).
    bytes_skipped : int
        Bytes the decoder could not place in any frame.
    failed_checks : int
        Frame candidates whose check byte or tail was wrong.
    anomalies : str
        Other products' frames, implausible ANCHOR_FRAME0 and displaced false frames
        (:meth:`uwbswarm.protocol.StreamStats.anomalies`; '' when none).
    """

    port: str
    elapsed_s: float
    bytes_in: int
    frames_by_type: dict[str, int]
    rates_hz: dict[str, float]
    tags_seen: tuple[int, ...]
    anchors_seen: tuple[int, ...]
    bytes_skipped: int
    failed_checks: int
    anomalies: str = ""

    @property
    def frames(self) -> int:
        """Total number of complete frames."""
        return sum(self.frames_by_type.values())

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            "port": self.port,
            "elapsed_s": round(self.elapsed_s, 3),
            "bytes_in": self.bytes_in,
            "frames": self.frames,
            "frames_by_type": dict(self.frames_by_type),
            "rates_hz": {k: round(v, 2) for k, v in self.rates_hz.items()},
            "tags_seen": list(self.tags_seen),
            "anchors_seen": list(self.anchors_seen),
            "bytes_skipped": self.bytes_skipped,
            "failed_checks": self.failed_checks,
            "anomalies": self.anomalies,
        }


@dataclass(frozen=True, slots=True)
class RecordResult:
    """The outcome of :func:`record`.

    Attributes
    ----------
    output : Path
        The capture file.
    port : str
    baud : int, bits per second
    bytes_written : int
        Size of the capture in bytes.
    stop_reason : StopReason
    summary : RecordSummary
        Final counts, with rates over the whole run.
    truncated_tail_bytes : int
        Bytes at the end of the capture that began a frame which never completed.
    reconnects : int
        Times the port was reopened after the device went away (``reconnect_s``).
    """

    output: Path
    port: str
    baud: int
    bytes_written: int
    stop_reason: StopReason
    summary: RecordSummary
    truncated_tail_bytes: int
    reconnects: int = 0

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            "output": str(self.output),
            "port": self.port,
            "baud": self.baud,
            "bytes_written": self.bytes_written,
            "stop_reason": self.stop_reason.value,
            "truncated_tail_bytes": self.truncated_tail_bytes,
            "reconnects": self.reconnects,
            "summary": self.summary.to_dict(),
        }


@dataclass(slots=True)
class _Tally:
    """Mutable running state behind a summary."""

    tags: set[int] = field(default_factory=set)
    anchors: set[int] = field(default_factory=set)
    last_counts: dict[str, int] = field(default_factory=dict)
    last_time: float = 0.0
    first_seen: dict[str, float] = field(default_factory=dict)
    last_seen: dict[str, float] = field(default_factory=dict)


class Recorder:
    """Read a port chunk by chunk into a capture file, decoding as it goes.

    Parameters
    ----------
    port : str
        Serial device, pseudo-terminal path or pyserial URL.
    output : Path
        Capture file: created, or appended to with ``append``; never truncated.
    baud : int, bits per second
    read_timeout_s : float, seconds
        Longest a :meth:`poll` waits for the first byte.
    append : bool
        Add to a capture that already holds bytes (without it such a file is refused).

    Notes
    -----
    The port is opened before the file, so a missing or busy port leaves no empty capture behind.
    """

    def __init__(
        self,
        port: str,
        output: str | Path,
        baud: int = DEFAULT_BAUD,
        read_timeout_s: float = 0.05,
        append: bool = False,
    ) -> None:
        self.port = port
        self.output = Path(output)
        self.baud = baud
        self.read_timeout_s = read_timeout_s
        self.append = append
        self.decoder = StreamDecoder()
        self.bytes_in = 0
        self._unfed = b""  # written to the capture, not yet decoded
        self._serial: Any = None
        self._file: Any = None
        self._t0 = 0.0
        self._tally = _Tally()

    def open(self) -> Recorder:
        """Open the port, then the capture file.

        Raises
        ------
        DeviceError
            The port is missing, busy or not permitted.
        ConfigError
            The capture file cannot be created, or already holds bytes and ``append`` is off.
        """
        check_stream_output(self.output, self.append, what="capture output")
        self._serial = open_serial(self.port, self.baud, self.read_timeout_s)
        try:
            self.output.parent.mkdir(parents=True, exist_ok=True)
            # buffering=0: every write goes straight to the OS, which is what survives a SIGKILL; "ab"
            # never truncates (check_stream_output refused a capture with bytes unless appending was asked).
            self._file = open(self.output, "ab", buffering=0)  # closed in close()
        except OSError as err:
            self._serial.close()
            self._serial = None
            raise ConfigError(f"cannot create capture file {self.output}: {err.strerror or err}") from err
        self._t0 = time.monotonic()
        self._tally.last_time = self._t0
        return self

    @property
    def is_open(self) -> bool:
        return self._serial is not None

    def reopen(self) -> None:
        """Close the port and open it again (after the device went away); the capture stays open.

        Raises
        ------
        DeviceError
            The port is still missing or busy.
        """
        if self._serial is not None:
            try:
                self._serial.close()
            except Exception as err:  # the device is gone already
                log.debug("closing %s: %s", self.port, err)
            self._serial = None
        self._serial = open_serial(self.port, self.baud, self.read_timeout_s)

    def poll(self) -> list[Frame]:
        """Read what the port has (waiting at most ``read_timeout_s``), store it and decode it.

        Returns
        -------
        list of Frame
            The frames completed by the bytes read this time, in order (empty on a timeout). The bytes
            themselves are already in the capture; :attr:`bytes_in` counts them.

        Raises
        ------
        DeviceError
            The device went away (unplugged, or the emulator closed its pseudo-terminal).
        """
        if self._serial is None:
            raise DeviceError(f"recorder for {self.port!r} is not open")
        try:
            chunk = bytes(self._serial.read(1))
            if chunk:
                waiting = int(self._serial.in_waiting)
                if waiting:
                    chunk += bytes(self._serial.read(min(waiting, _MAX_CHUNK)))
        except (serial.SerialException, OSError) as err:
            raise DeviceError(f"serial port {self.port!r} stopped delivering data: {err}") from err
        if not chunk:
            return []
        self._write(chunk)
        return self._decode()

    def _decode(self) -> list[Any]:
        """Decode and count what was written since the last call (at close, what a Ctrl-C left undecoded)."""
        unfed, self._unfed = self._unfed, b""
        now = time.monotonic()
        tally = self._tally
        frames = self.decoder.feed(unfed)
        rows = ranges_from_frames(frames, View.VENDOR)
        tally.tags.update(rows.anchor.tag_id.tolist())
        tally.tags.update(rows.inter.node_a.tolist())
        tally.tags.update(rows.inter.node_b.tolist())
        tally.anchors.update(rows.anchor.anchor_id.tolist())
        for frame in frames:
            name = frame.FRAME_TYPE.name
            tally.first_seen.setdefault(name, now)
            tally.last_seen[name] = now
        return frames

    def _write(self, chunk: bytes) -> None:
        """Write ``chunk`` to the capture, counting each part as it lands (``bytes_in``, and the bytes the
        decoder has yet to see): a Ctrl-C between the write and the decoding then loses no count."""
        view = memoryview(chunk)
        while view:
            try:
                n = self._file.write(view)
            except OSError as err:
                raise DeviceError(f"cannot write capture file {self.output}: {err.strerror or err}") from err
            self._unfed, self.bytes_in = self._unfed + bytes(view[:n]), self.bytes_in + n
            view = view[n:]

    def summary(self, whole_run: bool = False) -> RecordSummary:
        """The counts so far; rates over the interval since the previous call, or over the whole run."""
        now = time.monotonic()
        stats = self.decoder.stats
        counts = {_type_name(k): int(v) for k, v in stats.frames_by_type.items() if v}
        if whole_run:
            # (n - 1) frames in the time from the first to the last: not diluted by the wait for the first
            rates = {}
            for k, v in counts.items():
                span = self._tally.last_seen.get(k, 0.0) - self._tally.first_seen.get(k, 0.0)
                rates[k] = (v - 1) / span if v > 1 and span > 0 else 0.0
        else:
            span = max(now - self._tally.last_time, 1e-9)
            rates = {k: (v - self._tally.last_counts.get(k, 0)) / span for k, v in counts.items()}
            self._tally.last_counts = dict(counts)
            self._tally.last_time = now
        return RecordSummary(
            port=self.port,
            elapsed_s=now - self._t0,
            bytes_in=self.bytes_in,
            frames_by_type=counts,
            rates_hz=rates,
            tags_seen=tuple(sorted(self._tally.tags)),
            anchors_seen=tuple(sorted(self._tally.anchors)),
            bytes_skipped=int(stats.bytes_skipped),
            failed_checks=int(stats.failed_checks),
            anomalies=stats.anomalies(),
        )

    def pending_tail(self) -> int:
        """After :meth:`close`: bytes at the end of the capture that begin a frame which never completed."""
        return int(self.decoder.stats.truncated_tail_bytes)

    def close(self) -> None:
        """Close the file and the port, and settle the decoder's counters (safe to call twice)."""
        if self._file is not None:
            self._file.close()
            self._file = None
            if self._unfed:
                self._decode()
            self.decoder.flush()
        if self._serial is not None:
            try:
                self._serial.close()
            except Exception as err:  # closing a vanished device may fail; the capture is already safe
                log.debug("closing %s: %s", self.port, err)
            self._serial = None

    def __enter__(self) -> Recorder:
        return self.open() if not self.is_open else self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _type_name(key: object) -> str:
    return str(getattr(key, "name", key))


def record(
    port: str,
    output: str | Path,
    baud: int = DEFAULT_BAUD,
    duration_s: float | None = None,
    on_update: Callable[[RecordSummary], None] | None = None,
    *,
    update_interval_s: float = 1.0,
    stop: threading.Event | None = None,
    append: bool = False,
    reconnect_s: float | None = None,
) -> RecordResult:
    """Record ``port`` into ``output`` until the duration ends, ``stop`` is set, Ctrl-C, or the device goes.

    Parameters
    ----------
    port : str
        Serial device, pseudo-terminal path or pyserial URL.
    output : Path
        Capture file (raw bytes): created, or appended to with ``append``; never truncated.
    baud : int, bits per second
    duration_s : float or None, seconds
        Stop after this long; None records until stopped.
    on_update : callable or None
        Called with a :class:`RecordSummary` about every ``update_interval_s`` (rates over that interval).
    update_interval_s : float, seconds
    stop : threading.Event or None
        Set it from another thread to end the recording.
    append : bool
        Add to a capture that already holds bytes (refused otherwise).
    reconnect_s : float or None, seconds
        When the device goes away, try to reopen the port every ``reconnect_s`` (until the duration ends,
        ``stop`` or Ctrl-C) instead of stopping with :attr:`StopReason.DISCONNECTED`.

    Returns
    -------
    RecordResult
        Ctrl-C (KeyboardInterrupt) is caught here and ends the recording like ``stop``, with the file closed.

    Raises
    ------
    DeviceError
        The port is missing, busy or not permitted.
    ConfigError
        The capture file cannot be created or holds bytes without ``append``, or ``duration_s`` or
        ``reconnect_s`` is not positive.
    """
    if duration_s is not None and not duration_s > 0:
        raise ConfigError(f"record duration is {duration_s} s; expected a positive number of seconds")
    if reconnect_s is not None and not reconnect_s > 0:
        raise ConfigError(f"reconnect period is {reconnect_s} s; expected a positive number of seconds")
    rec = Recorder(port, output, baud, append=append)
    rec.open()
    reason = StopReason.STOPPED
    reconnects = 0
    try:
        deadline = None if duration_s is None else time.monotonic() + duration_s
        next_update = time.monotonic() + update_interval_s

        def ended() -> StopReason | None:
            if stop is not None and stop.is_set():
                return StopReason.STOPPED
            if deadline is not None and time.monotonic() >= deadline:
                return StopReason.DURATION
            return None

        while (done := ended()) is None:
            try:
                rec.poll()
            except DeviceError as err:
                # Said once, by the caller (the CLI turns DISCONNECTED into its one error line).
                log.info("%s", err)
                if reconnect_s is None:
                    done = StopReason.DISCONNECTED
                    break
                while (done := ended()) is None:
                    try:
                        rec.reopen()
                    except DeviceError:
                        if stop is not None:
                            stop.wait(reconnect_s)
                        else:
                            time.sleep(reconnect_s)
                        continue
                    reconnects += 1
                    log.info("%s: reconnected", port)
                    break
                if done is not None:
                    break
            if on_update is not None and time.monotonic() >= next_update:
                on_update(rec.summary())
                next_update = time.monotonic() + update_interval_s
        reason = done
    except KeyboardInterrupt:
        reason = StopReason.INTERRUPTED
    finally:
        rec.close()
    return RecordResult(
        output=rec.output,
        port=port,
        baud=baud,
        bytes_written=rec.bytes_in,
        stop_reason=reason,
        summary=rec.summary(whole_run=True),
        truncated_tail_bytes=rec.pending_tail(),
        reconnects=reconnects,
    )
