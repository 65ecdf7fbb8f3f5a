"""``uwbswarm decode CAPTURE``: frames by type, skipped bytes, failed checks and the range tables.

The capture (raw ``.bin`` or a Zhang 2025 hex ``.mat``) is decoded by
:func:`uwbswarm.io.capture.decode_capture`.
``-o r.csv`` (or ``.parquet``) writes the range table in the range contract's columns (``t``, ``tag_id``,
``anchor_id``, ``range_m``, [``channel``], [``fp_rssi_db``, ``rx_rssi_db``], ``frame_index``,
``frame_type``, ``offset``); when the capture has inter-node (tag-tag) ranges they go beside it to
``r.inter.csv`` (``t``, ``node_a``, ``node_b``, ``range_m``, ...). Without ``-o`` the first rows are shown.

ANCHOR_FRAME0 anchors A0..A7 are 1..8. Its blocks are read in the view that fits the capture unless
``--view`` says otherwise: a Zhang 2025 hex ``.mat`` in the positional view (block k is tag k + 1, as the
dataset's tables number the UAVs; its id bytes are not UAV ids), a raw ``.bin`` in the vendor view (blocks
with id byte 0xFF, which a LinkTrack uses for a tag it did not hear, dropped; tag = the id byte).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from uwbswarm.cli.common import add_format_option, progress
from uwbswarm.protocol.view import View

if TYPE_CHECKING:  # the tabular side (pandas) is imported when the command runs, so --help starts at once
    from uwbswarm.io.capture import DecodeResult

__all__ = ["register"]

_PREVIEW_ROWS = 10


def _summary(result: DecodeResult, output: Path | None, inter_output: Path | None) -> dict[str, Any]:
    s = result.stats
    table = result.ranges
    return {
        "capture": str(result.path),
        "bytes": result.size_bytes,
        "view": result.view.value,
        "frames": s.frames,
        "frames_by_type": s.frames_by_type,
        "bytes_skipped": s.bytes_skipped,
        "failed_checks": s.failed_checks,
        "bad_lengths": s.bad_lengths,
        "truncated_tail_bytes": s.truncated_tail_bytes,
        "unsupported_by_type": s.unsupported_by_type,
        "implausible": s.implausible,
        "displaced": s.displaced,
        "ranges": len(table),
        "tags": sorted(int(t) for t in table["tag_id"].unique()),
        "anchors": sorted(int(a) for a in table["anchor_id"].unique()),
        "inter_ranges": len(result.inter),
        "t": [float(table["t"].min()), float(table["t"].max())] if len(table) else None,
        "output": str(output) if output is not None else None,
        "inter_output": str(inter_output) if inter_output is not None else None,
    }


def _run(args: argparse.Namespace) -> int:
    from uwbswarm.io.capture import decode_capture, inter_path
    from uwbswarm.io.estimates import check_output
    from uwbswarm.io.tables import write_table

    if args.output:  # before any work: a bad -o (or its inter-node neighbour) fails at once
        check_output(args.output, (".csv", ".parquet"))
        check_output(inter_path(args.output), (".csv", ".parquet"))
    result = decode_capture(
        args.capture,
        view=args.view,
        variable=args.variable,
        channel=args.channel,
        chunk_loop=lambda starts: progress(starts, args, "decode", total=len(starts)),
    )
    output = Path(args.output) if args.output else None
    inter_output = None
    if output is not None:
        write_table(result.ranges, output)
        if len(result.inter):
            inter_output = write_table(result.inter, inter_path(output))
    summary = _summary(result, output, inter_output)
    if args.format == "json":
        print(json.dumps(summary, indent=2))
        return 0
    by_type = ", ".join(f"{k} {v}" for k, v in sorted(summary["frames_by_type"].items())) or "none"
    print(f"capture        {summary['capture']} ({summary['bytes']} bytes)")
    print(f"frames         {summary['frames']} ({by_type})")
    print(f"bytes skipped  {summary['bytes_skipped']}")
    print(f"failed checks  {summary['failed_checks']} (bad lengths {summary['bad_lengths']})")
    print(f"truncated tail {summary['truncated_tail_bytes']} bytes")
    if s_unsupported := summary["unsupported_by_type"]:
        other = ", ".join(f"{k} {v}" for k, v in sorted(s_unsupported.items()))
        print(f"other products {other} (frames of Nooploop products uwbswarm does not decode)")
    if summary["implausible"] or summary["displaced"]:
        checks = ", ".join(f"{k} {v}" for k, v in sorted(summary["implausible"].items())) or "none"
        print(
            f"rejected       implausible ANCHOR_FRAME0 ({checks}); "
            f"displaced false frames {summary['displaced']}"
        )
    print(
        f"ranges         {summary['ranges']} rows ({summary['view']} view), tags {summary['tags']}, "
        f"anchors {summary['anchors']}"
    )
    print(f"inter-node     {summary['inter_ranges']} rows")
    if output is not None:
        print(f"written        {output}" + (f" and {inter_output}" if inter_output is not None else ""))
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
    parser.add_argument(
        "-o",
        "--output",
        help="write the range table here (.csv or .parquet); inter-node ranges go to OUTPUT's stem + "
        "'.inter' + suffix when there are any",
    )
    parser.add_argument(
        "--view",
        choices=[v.value for v in View],
        default=None,
        help="ANCHOR_FRAME0 tags: positional (block k is tag k + 1; default for a hex .mat) or vendor "
        "(valid blocks, tag = id byte; default for a raw capture)",
    )
    parser.add_argument("--variable", help="the .mat variable holding the hex capture (default: autodetect)")
    parser.add_argument(
        "--channel", type=int, metavar="N", help="add a channel column with N (the LinkTrack channel)"
    )
    add_format_option(parser)
    parser.set_defaults(func=_run)
