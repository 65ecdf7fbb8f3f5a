"""``uwbswarm decode CAPTURE``: frames by type, skipped bytes, failed checks and the tidy range table.

The capture (raw ``.bin`` or a Zhang 2025 hex ``.mat``) goes through the stream decoder in 64 KiB chunks,
which gives the counters; the decoded frames become the tidy range table, written with ``-o`` (CSV or
Parquet by suffix) and otherwise previewed on stdout.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from uwbswarm.cli.common import add_format_option, progress
from uwbswarm.protocol.capture import read_capture
from uwbswarm.protocol.frames import Frame
from uwbswarm.protocol.stream import StreamDecoder, StreamStats
from uwbswarm.protocol.view import View

if TYPE_CHECKING:  # the tabular side (pandas) is imported when the command runs, so --help starts at once
    import pandas as pd

__all__ = ["DecodeResult", "decode_capture", "register"]

_CHUNK = 64 * 1024
_PREVIEW_ROWS = 10


@dataclass(frozen=True, slots=True)
class DecodeResult:
    """What ``uwbswarm decode`` reports: the capture size, the decoder counters and the range table."""

    path: Path
    size_bytes: int
    stats: StreamStats
    ranges: pd.DataFrame


def decode_capture(
    path: str | Path, view: View | str = View.VENDOR, variable: str | None = None, args: Any = None
) -> DecodeResult:
    """Read and stream-decode a capture file; ``args`` (the CLI namespace) only drives the progress bar."""
    from uwbswarm.protocol.ranges import ranges_from_frames

    path = Path(path)
    data = read_capture(path, variable=variable)
    dec = StreamDecoder()
    pairs: list[tuple[int, Frame]] = []
    view_bytes = memoryview(data)
    starts = range(0, len(data), _CHUNK)
    chunks = progress(starts, args, "decode", total=len(starts)) if args is not None else starts
    for i in chunks:
        pairs += dec.feed_with_offsets(view_bytes[i : i + _CHUNK])
    pairs += dec.flush_with_offsets()
    table = ranges_from_frames([f for _, f in pairs], [o for o, _ in pairs], view=view)
    return DecodeResult(path, len(data), dec.stats, table)


def _summary(result: DecodeResult, output: Path | None) -> dict[str, Any]:
    s = result.stats
    table = result.ranges
    return {
        "capture": str(result.path),
        "bytes": result.size_bytes,
        "frames": s.frames,
        "frames_by_type": s.frames_by_type,
        "bytes_skipped": s.bytes_skipped,
        "failed_checks": s.failed_checks,
        "bad_lengths": s.bad_lengths,
        "truncated_tail_bytes": s.truncated_tail_bytes,
        "ranges": len(table),
        "tags": sorted(int(t) for t in table["tag_id"].unique()),
        "anchors": sorted(int(a) for a in table["anchor_id"].unique()),
        "time_s": [float(table["time_s"].min()), float(table["time_s"].max())] if len(table) else None,
        "output": str(output) if output is not None else None,
    }


def _run(args: argparse.Namespace) -> int:
    result = decode_capture(args.capture, view=args.view, variable=args.variable, args=args)
    output = Path(args.output) if args.output else None
    if output is not None:
        from uwbswarm.io.tables import write_table

        write_table(result.ranges, output)
    summary = _summary(result, output)
    if args.format == "json":
        print(json.dumps(summary, indent=2))
        return 0
    by_type = ", ".join(f"{k} {v}" for k, v in sorted(summary["frames_by_type"].items())) or "none"
    print(f"capture        {summary['capture']} ({summary['bytes']} bytes)")
    print(f"frames         {summary['frames']} ({by_type})")
    print(f"bytes skipped  {summary['bytes_skipped']}")
    print(f"failed checks  {summary['failed_checks']} (bad lengths {summary['bad_lengths']})")
    print(f"truncated tail {summary['truncated_tail_bytes']} bytes")
    print(f"ranges         {summary['ranges']} rows, tags {summary['tags']}, anchors {summary['anchors']}")
    if output is not None:
        print(f"written        {output}")
    elif len(result.ranges):
        print(result.ranges.head(_PREVIEW_ROWS).to_string(index=False))
    return 0


def register(sub: Any) -> None:
    """Add the ``decode`` subcommand."""
    parser = sub.add_parser(
        "decode",
        help="decode an NLink capture (.bin or Zhang hex .mat) into frames and a tidy range table",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("capture", help="capture file: raw .bin, or a .mat holding a hex char N x 2 variable")
    parser.add_argument("-o", "--output", help="write the range table here (.csv or .parquet)")
    parser.add_argument(
        "--view",
        choices=[v.value for v in View],
        default=View.VENDOR.value,
        help="ANCHOR_FRAME0 tags: vendor (valid blocks, tag = id byte) or positional (tag = block index)",
    )
    parser.add_argument("--variable", help="the .mat variable holding the hex capture (default: autodetect)")
    add_format_option(parser)
    parser.set_defaults(func=_run)
