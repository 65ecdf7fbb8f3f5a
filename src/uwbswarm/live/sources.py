"""Byte sources of the live pipeline: a serial port or pseudo-terminal that survives unplugging, or a replay.

A source is iterated with :meth:`events` and yields two kinds of items: :class:`Chunk` (bytes with the
instant ``read`` returned them, on the ``time.perf_counter`` clock) and :class:`~uwbswarm.live.records.
LinkStatus` (the link changed state). The port given to ``uwbswarm live`` picks the source
(:func:`open_source`):

* a device path (``/dev/ttyUSB0``, a pseudo-terminal such as the emulator's ``/dev/pts/N``, a udev symlink)
  or a pyserial URL: :class:`SerialLink`. A read error (the device was unplugged, the emulator closed) is
  reported as ``disconnected`` and the port is reopened every ``reconnect_s`` until it comes back (a port
  that cannot be opened at all is an error of :meth:`SerialLink.open`, at start-up); no bytes
  for ``stall_s`` is reported as ``stalled``, and the first bytes after that as ``running`` again.
* ``replay:BAG``: :class:`BagReplay` plays a ROS 1 / ROS 2 bag's UWB ranges at their recorded rate;
* ``replay:FILE``: :class:`ReplayLink` plays a capture's frames at its real rate (the frames' own
  ``local_time`` clock), then reports ``ended``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
import serial

from uwbswarm.device.serial_port import DEFAULT_BAUD, open_serial
from uwbswarm.device.sources import Pacing, ReplaySource
from uwbswarm.errors import ConfigError, DeviceError
from uwbswarm.live.records import LinkState, LinkStatus

__all__ = [
    "REPLAY_PREFIX",
    "BagReplay",
    "Chunk",
    "LinkSource",
    "RangeRows",
    "ReplayLink",
    "SerialLink",
    "open_source",
]

log = logging.getLogger(__name__)

#: Port prefix that selects a capture replay.
REPLAY_PREFIX = "replay:"
# Read timeout of the port: how often the loop looks at the stop flag and the stall clock (seconds).
_READ_TIMEOUT_S = 0.05


@dataclass(frozen=True, slots=True)
class Chunk:
    """Bytes as one read returned them; ``arrival`` is ``time.perf_counter()`` just after the read, s."""

    data: bytes
    arrival: float


class LinkSource(Protocol):
    """What the pipeline reads from."""

    port: str

    def events(self, stop: threading.Event) -> Iterator[Chunk | RangeRows | LinkStatus]:
        """Yield chunks (or a bag's range rows) and link-state changes until ``stop`` or the end."""
        ...


class SerialLink:
    """A serial port or pseudo-terminal, reopened after errors.

    Parameters
    ----------
    port : str
        Device path or pyserial URL.
    baud : int, bit/s
    stall_s : float, s
        Silence after which the link is reported ``stalled``.
    reconnect_s : float, s
        Wait between attempts to reopen a lost port.
    clock : callable returning seconds since the run started (time stamps of the status records)
    opener : callable(port, baud, timeout) -> serial port, optional
        Replaces :func:`uwbswarm.device.serial_port.open_serial` (tests).
    """

    def __init__(
        self,
        port: str,
        baud: int = DEFAULT_BAUD,
        stall_s: float = 1.0,
        reconnect_s: float = 0.5,
        clock: Callable[[], float] | None = None,
        opener: Callable[[str, int, float], Any] | None = None,
    ) -> None:
        if not stall_s > 0 or not reconnect_s > 0:
            raise ConfigError(f"stall time {stall_s} s and reconnect period {reconnect_s} s must be > 0")
        self.port = port
        self.baud = baud
        self.stall_s = stall_s
        self.reconnect_s = reconnect_s
        start = time.monotonic()
        self._clock = clock if clock is not None else (lambda: time.monotonic() - start)
        self._open = opener if opener is not None else open_serial
        self.reconnects = 0
        self._first: Any = None  # the port opened by open(), read first by events()

    def open(self) -> SerialLink:
        """Open the port once now, so that a missing, busy or forbidden port is an error at start-up.

        Reconnecting (``reconnect_s``) is for a port that was there and went away; :meth:`events` reads this
        handle first.

        Raises
        ------
        DeviceError
            The port cannot be opened.
        """
        if self._first is None:
            self._first = self._open(self.port, self.baud, _READ_TIMEOUT_S)
        return self

    def _status(self, state: LinkState, message: str = "") -> LinkStatus:
        log.info("%s: %s %s", self.port, state.value, message)
        return LinkStatus(self._clock(), state, self.port, message)

    def _connect(self, stop: threading.Event, first: bool) -> Iterator[LinkStatus | Any]:
        """Yield status changes while trying to open; the last item is the open port (None if stopped)."""
        reported = False
        if first:
            yield self._status(LinkState.CONNECTING, f"opening at {self.baud} baud")
        if first and self._first is not None:
            handle, self._first = self._first, None
            yield self._status(LinkState.RUNNING, "port open")
            yield handle
            return
        while not stop.is_set():
            try:
                handle = self._open(self.port, self.baud, _READ_TIMEOUT_S)
            except DeviceError as err:
                if not reported:
                    yield self._status(
                        LinkState.DISCONNECTED, f"{err}; retrying every {self.reconnect_s:g} s"
                    )
                    reported = True
                stop.wait(self.reconnect_s)
                continue
            if not first:
                self.reconnects += 1
            yield self._status(LinkState.RUNNING, "port open" if first else "reconnected")
            yield handle
            return
        yield None

    def events(self, stop: threading.Event) -> Iterator[Chunk | LinkStatus]:
        """Read until ``stop`` is set, reconnecting after errors (see the class notes)."""
        first = True
        while not stop.is_set():
            handle = None
            for item in self._connect(stop, first):
                if isinstance(item, LinkStatus):
                    yield item
                else:
                    handle = item
            first = False
            if handle is None:
                return
            try:
                yield from self._read(handle, stop)
            finally:
                try:
                    handle.close()
                except (OSError, serial.SerialException):
                    pass  # the device is gone already; nothing more to release

    def _read(self, handle: Any, stop: threading.Event) -> Iterator[Chunk | LinkStatus]:
        last_data = time.monotonic()
        stalled = False
        while not stop.is_set():
            try:
                data = handle.read(handle.in_waiting or 1)
                if data and handle.in_waiting:
                    data += handle.read(handle.in_waiting)
            except (OSError, serial.SerialException) as err:
                detail = str(err).splitlines()[0] if str(err) else type(err).__name__
                yield self._status(LinkState.DISCONNECTED, f"read failed: {detail}")
                return
            now = time.monotonic()
            if data:
                arrival = time.perf_counter()
                last_data = now
                if stalled:
                    stalled = False
                    yield self._status(LinkState.RUNNING, "data again")
                yield Chunk(bytes(data), arrival)
            elif not stalled and now - last_data >= self.stall_s:
                stalled = True
                yield self._status(LinkState.STALLED, f"no data for {self.stall_s:g} s")


class ReplayLink:
    """Replay the frames of a capture file at the rate they were recorded (their ``local_time`` clock).

    Parameters
    ----------
    path : str or Path
        The capture (raw bytes as ``uwbswarm record`` or ``live --record`` write them).
    speed : float
        Playback speed factor (1 = real time).
    clock : callable returning seconds since the run started
    """

    def __init__(
        self, path: str | Path, speed: float = 1.0, clock: Callable[[], float] | None = None
    ) -> None:
        if not speed > 0:
            raise ConfigError(f"--speed {speed}: the replay speed must be > 0")
        self.path = Path(path)
        self.port = f"{REPLAY_PREFIX}{path}"
        if self.path.is_dir():
            raise DeviceError(
                f"replay capture {self.path} is a folder: a capture is a file, and a ROS 2 bag folder holds "
                "a metadata.yaml, which this one has none of"
            )
        if not self.path.is_file():
            raise DeviceError(f"replay capture {self.path} does not exist")
        self.speed = speed
        self.behind = ""  # set at the end of the replay: whether it kept the asked speed (:func:`_pace`)
        self._source = ReplaySource(self.path, pacing=Pacing.LOCAL_TIME)
        start = time.monotonic()
        self._clock = clock if clock is not None else (lambda: time.monotonic() - start)

    def __len__(self) -> int:
        return len(self._source)

    def open(self) -> ReplayLink:
        """Nothing to open: the capture was read when the link was made (a missing file raised there)."""
        return self

    def events(self, stop: threading.Event) -> Iterator[Chunk | LinkStatus]:
        """Yield each frame's bytes at its due time, then ``ended``."""
        yield LinkStatus(self._clock(), LinkState.RUNNING, self.port, f"replaying {len(self)} frames")
        t0, span = time.monotonic(), 0.0
        for item in self._source.frames():
            delay = t0 + item.time_s / self.speed - time.monotonic()
            if delay > 0 and stop.wait(delay):
                return
            if stop.is_set():
                return
            span = item.time_s
            yield Chunk(item.data, time.perf_counter())
        self.behind = _pace(t0, span, self.speed)
        yield LinkStatus(self._clock(), LinkState.ENDED, self.port, "end of capture")


@dataclass(frozen=True, slots=True, eq=False)
class RangeRows:
    """The ranges of one bag message time, in the range contract's columns (what a bag replay yields).

    Attributes
    ----------
    t : float, s
        The bag time of the rows (receive time, or header stamps with ``--time header``).
    arrival : float
        ``time.perf_counter()`` when the rows were released.
    tag_id, anchor_id, range_m : (R,) arrays
        Anchor-tag ranges (nlink_parser frames).
    node_a, node_b, inter_m : (I,) arrays
        Inter-node ranges (Range topics): which of the two nodes is an anchor is the anchors table's call.
    """

    t: float
    arrival: float
    tag_id: npt.NDArray[np.int64]
    anchor_id: npt.NDArray[np.int64]
    range_m: npt.NDArray[np.float64]
    node_a: npt.NDArray[np.int64]
    node_b: npt.NDArray[np.int64]
    inter_m: npt.NDArray[np.float64]


class BagReplay:
    """Replay the UWB ranges of a ROS bag (:func:`uwbswarm.io.bags.read_bag`) at their recorded rate.

    Rows that share a time (one message, or one nlink_parser frame) are released together, at their bag time
    divided by ``speed`` after the first.
    """

    def __init__(
        self, path: str | Path, speed: float = 1.0, clock: Callable[[], float] | None = None
    ) -> None:
        from uwbswarm.io.bags import read_bag

        if not speed > 0:
            raise ConfigError(f"--speed {speed}: the replay speed must be > 0")
        self.port = f"{REPLAY_PREFIX}{path}"
        self.speed = speed
        self.behind = ""  # set at the end of the replay: whether it kept the asked speed (:func:`_pace`)
        tables = read_bag(path)
        inter = tables.inter.frame
        parts = [inter[["t"]].assign(kind=1, a=inter["node_a"], b=inter["node_b"], r=inter["range_m"])]
        if tables.ranges is not None:
            r = tables.ranges.frame
            parts.append(r[["t"]].assign(kind=0, a=r["tag_id"], b=r["anchor_id"], r=r["range_m"]))
        import pandas as pd

        rows = pd.concat(parts, ignore_index=True).sort_values("t", kind="stable")
        self._t = rows["t"].to_numpy(np.float64)
        self._kind = rows["kind"].to_numpy(np.int64)
        self._a, self._b = rows["a"].to_numpy(np.int64), rows["b"].to_numpy(np.int64)
        self._r = rows["r"].to_numpy(np.float64)
        start = time.monotonic()
        self._clock = clock if clock is not None else (lambda: time.monotonic() - start)

    def __len__(self) -> int:
        return int(self._t.size)

    def open(self) -> BagReplay:
        """Nothing to open: the bag was read when the replay was made (a bad bag raised there)."""
        return self

    def events(self, stop: threading.Event) -> Iterator[RangeRows | LinkStatus]:
        """Yield each time's rows at its due time, then ``ended``."""
        yield LinkStatus(self._clock(), LinkState.RUNNING, self.port, f"replaying {len(self)} ranges")
        if len(self):
            cuts = np.flatnonzero(np.diff(self._t) != 0) + 1
            t0, first = time.monotonic(), self._t[0]
            for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, len(self)], strict=True):
                delay = t0 + (self._t[lo] - first) / self.speed - time.monotonic()
                if delay > 0 and stop.wait(delay):
                    return
                if stop.is_set():
                    return
                sl = slice(int(lo), int(hi))
                anchor, inter = self._kind[sl] == 0, self._kind[sl] == 1
                a, b, r = self._a[sl], self._b[sl], self._r[sl]
                yield RangeRows(
                    float(self._t[lo]),
                    time.perf_counter(),
                    a[anchor],
                    b[anchor],
                    r[anchor],
                    a[inter],
                    b[inter],
                    r[inter],
                )
            self.behind = _pace(t0, float(self._t[-1] - first), self.speed)
        yield LinkStatus(self._clock(), LinkState.ENDED, self.port, "end of bag")


#: A replay that took this much longer than ``span / speed`` says it fell behind.
_BEHIND = 1.25


def _pace(t0: float, span: float, speed: float) -> str:
    """What a replay started at ``t0`` (monotonic) over ``span`` s of data says when it took more than
    :data:`_BEHIND` times ``span / speed`` (the pipeline did not keep up; every frame was still processed);
    else ""."""
    took = time.monotonic() - t0
    if span <= 0.0 or took <= _BEHIND * span / speed:
        return ""
    return (
        f"the replay ran at {span / took:.2g} times real time, not the asked --speed {speed:g}: the pipeline "
        "could not keep up (every frame was still processed)"
    )


def open_source(
    port: str,
    baud: int = DEFAULT_BAUD,
    stall_s: float = 1.0,
    reconnect_s: float = 0.5,
    clock: Callable[[], float] | None = None,
    speed: float = 1.0,
) -> SerialLink | ReplayLink | BagReplay:
    """The source for a ``live`` PORT argument: ``replay:FILE`` (a capture or a bag, played at ``speed``
    times its recorded rate), a serial port or URL."""
    if not port:
        raise ConfigError("PORT is empty; expected a serial device, a pseudo-terminal or replay:FILE")
    if port.startswith(REPLAY_PREFIX):
        from uwbswarm.io.bags import is_bag

        path = port[len(REPLAY_PREFIX) :]
        if is_bag(path):
            return BagReplay(path, speed=speed, clock=clock)
        return ReplayLink(path, speed=speed, clock=clock)
    if speed != 1.0:
        raise ConfigError(f"--speed {speed:g} applies to replay:FILE; {port} is a live device")
    return SerialLink(port, baud, stall_s, reconnect_s, clock)
