"""Where the live pipeline's fixes go: newline-delimited JSON (a text stream or UDP) and a terminal table.

A sink is anything with the three methods of :class:`Sink`. The pipeline calls :meth:`Sink.publish` once per
decoded frame, from the thread that reads the device, so a sink must return quickly; it calls
:meth:`Sink.status` when the link changes state and :meth:`Sink.close` once at the end. The MAVLink sink is in
:mod:`uwbswarm.live.mavlink` and the web view's in :mod:`uwbswarm.live.server`.
"""

from __future__ import annotations

import logging
import socket
import time
from collections.abc import Callable
from typing import Any, Protocol, TextIO

import numpy as np

from uwbswarm.errors import ConfigError
from uwbswarm.live.records import (
    FixBatch,
    LinkState,
    LinkStatus,
    TagFix,
    anchors_record,
    batch_records,
    dumps,
    status_record,
)

__all__ = ["NdjsonSink", "Sink", "TerminalTable", "UdpJsonSink", "parse_host_port"]

log = logging.getLogger(__name__)


class Sink(Protocol):
    """The interface every output implements."""

    def publish(self, batch: FixBatch) -> None:
        """Take the fixes of one frame."""

    def status(self, status: LinkStatus) -> None:
        """Take a change of the link state."""

    def close(self) -> None:
        """Flush and release resources."""


def parse_host_port(text: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """Parse ``HOST:PORT`` or ``:PORT`` (host defaults to ``default_host``); the port must be 0..65535."""
    host, sep, port_text = text.rpartition(":")
    if not sep:
        raise ConfigError(f"address {text!r} has no port; expected HOST:PORT or :PORT")
    try:
        port = int(port_text)
    except ValueError as err:
        raise ConfigError(f"address {text!r}: port {port_text!r} is not an integer") from err
    if not 0 <= port <= 65535:
        raise ConfigError(f"address {text!r}: port {port} outside 0..65535")
    return (host or default_host).strip("[]"), port


class NdjsonSink:
    """Write one JSON object per line to a text stream (stdout, a fixes file).

    Parameters
    ----------
    stream : TextIO
    anchors : tuple of ((M,) ids, (M, 3) positions in m), optional
        Written first as an ``anchors`` record, so a fixes file carries its geometry for playback (the
        pipeline also announces its anchors through :meth:`set_anchors`).
    flush : bool
        Flush after every frame (what a pipe reader wants).
    """

    def __init__(self, stream: TextIO, anchors: tuple[Any, Any] | None = None, flush: bool = True) -> None:
        self._stream = stream
        self._flush = flush
        self.broken = False
        if anchors is not None:
            self._write([anchors_record(*anchors)])

    def _write(self, records: list[dict[str, Any]]) -> None:
        if not records or self.broken:
            return
        try:
            self._stream.write(b"".join(dumps(r) + b"\n" for r in records).decode())
            if self._flush:
                self._stream.flush()
        except BrokenPipeError:
            # The reader went away (``live --json | head``): stop writing; the other outputs go on.
            self.broken = True
            log.warning("JSON output closed by its reader; no more fixes are written there")

    def set_anchors(self, ids: Any, positions: Any) -> None:
        """Write an ``anchors`` record: (M,) ids, (M, 3) positions in m."""
        self._write([anchors_record(ids, positions)])

    def publish(self, batch: FixBatch) -> None:
        """Write every fix of the frame, one line each."""
        self._write(batch_records(batch, time.perf_counter() - batch.arrival if batch.arrival else None))

    def status(self, status: LinkStatus) -> None:
        """Write a ``status`` line."""
        self._write([status_record(status)])

    def close(self) -> None:
        """Flush the stream (the caller owns and closes it)."""
        if not self.broken:
            try:
                self._stream.flush()
            except BrokenPipeError:
                self.broken = True


class UdpJsonSink:
    """Send each JSON line as one UDP datagram to ``host:port`` (fire and forget, never blocks)."""

    def __init__(self, address: str) -> None:
        self.address = parse_host_port(address)
        try:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.setblocking(False)
        except OSError as err:
            raise ConfigError(f"--udp {address}: cannot open a UDP socket: {err}") from err

    def _send(self, records: list[dict[str, Any]]) -> None:
        for record in records:
            try:
                self._sock.sendto(dumps(record), self.address)
            except (BlockingIOError, ConnectionRefusedError):
                # A UDP consumer that is absent or slow must not stall the pipeline: drop the datagram.
                pass

    def publish(self, batch: FixBatch) -> None:
        """Send every fix of the frame, one datagram each."""
        self._send(batch_records(batch, time.perf_counter() - batch.arrival if batch.arrival else None))

    def status(self, status: LinkStatus) -> None:
        """Send a ``status`` datagram."""
        self._send([status_record(status)])

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()


def _fmt(value: float, width: int, digits: int) -> str:
    return f"{value:{width}.{digits}f}" if np.isfinite(value) else f"{'-':>{width}}"


class TerminalTable:
    """A table of the latest fix of every UAV, redrawn at most ``refresh_hz`` times a second.

    On a terminal (``ansi=True``) the table is redrawn in place; otherwise a new block is appended at each
    refresh, which is what a log file or a test reads.

    Parameters
    ----------
    stream : TextIO
    ansi : bool
        Clear the screen before each redraw.
    refresh_hz : float
        Redraw rate; the final table is always drawn by :meth:`close`.
    clock : callable returning seconds
    """

    HEADER = (
        f"{'tag':>4} {'x m':>8} {'y m':>8} {'z m':>8} {'σx m':>6} {'σy m':>6} {'σz m':>6} "
        f"{'used':>4} {'Hz':>5}  status"
    )

    def __init__(
        self,
        stream: TextIO,
        ansi: bool = False,
        refresh_hz: float = 4.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if refresh_hz <= 0:
            raise ConfigError(f"terminal refresh rate {refresh_hz} Hz; expected > 0")
        self._stream = stream
        self._ansi = ansi
        self._period = 1.0 / refresh_hz
        self._clock = clock
        self._last_draw = -np.inf
        self._latest: dict[int, TagFix] = {}
        self._link = "connecting"
        self._frames = 0
        self._latency_ms = float("nan")

    def publish(self, batch: FixBatch) -> None:
        """Remember the frame's fixes; redraw when the refresh period has passed."""
        for fix in batch.fixes:
            self._latest[fix.tag_id] = fix
        self._frames += 1
        self._latency_ms = batch.timing.latency * 1e3
        now = self._clock()
        if now - self._last_draw >= self._period:
            self._last_draw = now
            self._draw()

    def status(self, status: LinkStatus) -> None:
        """Show the link state in the title line; a stall or disconnection is drawn at once."""
        self._link = status.state.value + (f" ({status.message})" if status.message else "")
        if status.state in (LinkState.STALLED, LinkState.DISCONNECTED):
            self._draw()

    def close(self) -> None:
        """Draw the final table."""
        self._draw()

    def render(self) -> str:
        """The table as text (title, header, one row per UAV in tag order)."""
        lines = [
            f"link: {self._link}   frames: {self._frames}   latency: {_fmt(self._latency_ms, 0, 2)} ms",
            self.HEADER,
        ]
        for tag in sorted(self._latest):
            fix = self._latest[tag]
            x, y, z = fix.position
            sx, sy, sz = fix.sigma
            lines.append(
                f"{tag:>4} {_fmt(x, 8, 3)} {_fmt(y, 8, 3)} {_fmt(z, 8, 3)} {_fmt(sx, 6, 3)} {_fmt(sy, 6, 3)} "
                f"{_fmt(sz, 6, 3)} {fix.n_used:>4} {_fmt(fix.rate_hz, 5, 1)}  {fix.status}"
            )
        return "\n".join(lines) + "\n"

    def _draw(self) -> None:
        text = self.render()
        if self._ansi:
            text = "\x1b[H\x1b[2J" + text
        else:
            text += "\n"
        self._stream.write(text)
        self._stream.flush()
