"""``uwbswarm record PORT -o capture.bin``: save a LinkTrack serial stream, decoding it live.

The live summary (refreshed about once a second) goes to stderr when it is a terminal; the final summary
to stdout, as text or JSON. Ctrl-C or SIGTERM ends the recording cleanly with the capture closed. A
missing, busy or forbidden port is one line on stderr and exit code 1; so is a device that goes away during
the recording (after the summary, with the capture kept), unless ``--reconnect`` waits for it to come back.
An existing capture is never truncated: it is refused, or appended to with ``--force``.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from uwbswarm.cli.common import add_format_option, check_positive
from uwbswarm.device.recorder import RecordResult, RecordSummary, StopReason, record
from uwbswarm.device.serial_port import DEFAULT_BAUD
from uwbswarm.errors import DeviceError

__all__ = ["format_live", "format_result", "register"]

#: Wait between attempts to reopen a lost port with ``--reconnect``, s (as ``uwbswarm live``).
RECONNECT_S = 0.5


def _rates(summary: RecordSummary) -> str:
    if not summary.frames_by_type:
        return "no frames yet"
    return ", ".join(f"{name} {rate:.1f}/s" for name, rate in sorted(summary.rates_hz.items()))


def _ids(ids: tuple[int, ...]) -> str:
    return ",".join(map(str, ids)) if ids else "-"


def format_live(summary: RecordSummary) -> str:
    """One status line: elapsed time, bytes, frames/s per type, tags and anchors seen, skipped bytes."""
    return (
        f"{summary.elapsed_s:6.1f} s  {summary.bytes_in} B  {summary.frames} frames  [{_rates(summary)}]  "
        f"tags {_ids(summary.tags_seen)}  anchors {_ids(summary.anchors_seen)}  "
        f"skipped {summary.bytes_skipped} B  failed checks {summary.failed_checks}"
    )


def format_result(result: RecordResult) -> str:
    """The final summary as a few lines of text."""
    s = result.summary
    lines = [
        f"capture        {result.output}",
        f"port           {result.port} at {result.baud} baud",
        f"stopped by     {result.stop_reason.value} after {s.elapsed_s:.1f} s",
        f"bytes          {result.bytes_written}",
        f"frames         {s.frames}",
    ]
    width = max((len(name) for name in s.frames_by_type), default=0)
    for name, n in sorted(s.frames_by_type.items()):
        lines.append(f"  {name:<{width}}  {n} ({s.rates_hz.get(name, 0.0):.1f}/s)")
    lines += [
        f"tags seen      {_ids(s.tags_seen)}",
        f"anchors seen   {_ids(s.anchors_seen)}"
        + ("  (A0..A7 are anchor_id 1..8, as in decode and the range tables)" if s.anchors_seen else ""),
        f"bytes skipped  {s.bytes_skipped}",
        f"failed checks  {s.failed_checks}",
        f"partial tail   {result.truncated_tail_bytes} B",
    ]
    if s.anomalies:
        lines.append(f"also           {s.anomalies}")
    return "\n".join(lines)


def _run(args: argparse.Namespace) -> int:
    # Out of its range a value is a uwbswarm error (exit 1); one that does not parse is argparse's (exit 2).
    check_positive("--duration", args.duration, "s")
    live = not args.quiet
    tty = sys.stderr.isatty()

    def on_update(summary: RecordSummary) -> None:
        sys.stderr.write("\r\x1b[2K" + format_live(summary))
        sys.stderr.flush()

    def interrupt(*_: object) -> None:
        raise KeyboardInterrupt  # the recorder ends on it as on Ctrl-C: the capture closed, the summary said

    # SIGTERM (kill, a service manager) ends a recording as Ctrl-C does; it ended the process at once, with
    # no summary (the capture itself was whole: it is written as it comes).
    previous = (
        signal.signal(signal.SIGTERM, interrupt)
        if threading.current_thread() is threading.main_thread()
        else None
    )
    try:
        result = record(
            args.port,
            args.output,
            baud=args.baud,
            duration_s=args.duration,
            # The refreshed summary is for a terminal; off one, a failure stays the one line on stderr.
            on_update=on_update if live and tty else None,
            append=args.force,
            reconnect_s=RECONNECT_S if args.reconnect else None,
        )
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    if live and tty:
        sys.stderr.write("\n")
    if args.format == "json":
        print(json.dumps(result.to_dict(), indent=2))
    else:
        print(format_result(result))
    sys.stdout.flush()
    if result.stop_reason is StopReason.DISCONNECTED:
        raise DeviceError(
            f"{result.port} went away after {result.summary.elapsed_s:.1f} s; {result.output} keeps the "
            f"{result.bytes_written} bytes received (--reconnect waits for the device to come back)"
        )
    return 0


def register(sub: Any) -> None:
    """Add the ``record`` subcommand."""
    parser = sub.add_parser(
        "record",
        help="record a LinkTrack serial port to a raw capture, decoding live",
        description=(
            "Read PORT (a serial device, a pseudo-terminal such as the one 'uwbswarm emulate' prints, or a "
            "pyserial URL), append the raw bytes to the capture as they arrive and show a live summary on "
            "stderr. Ctrl-C ends the recording."
        ),
    )
    parser.add_argument("port", metavar="PORT", help="serial port, e.g. /dev/ttyUSB0, COM3, /dev/pts/4")
    parser.add_argument("-o", "--output", type=Path, required=True, help="capture file to write (raw bytes)")
    parser.add_argument("--baud", type=int, default=DEFAULT_BAUD, help=f"baud rate (default {DEFAULT_BAUD})")
    parser.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    parser.add_argument(
        "--force", action="store_true", help="append to a capture that already holds bytes (never truncated)"
    )
    parser.add_argument(
        "--reconnect",
        action="store_true",
        help=f"when the device goes away, reopen the port every {RECONNECT_S:g} s (default: stop, exit 1)",
    )
    add_format_option(parser)
    parser.set_defaults(func=_run)
