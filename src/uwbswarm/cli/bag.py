"""``uwbswarm bag``: what a ROS 1 / ROS 2 bag holds, and its UWB ranges, truth and anchors as tables.

- ``uwbswarm bag info BAG`` lists topics, types, counts, rates and the time span, and which topics uwbswarm
  can use and as what;
- ``uwbswarm bag convert BAG -o DIR`` writes ``inter_ranges.csv`` (twins merged), ``truth.csv`` (with
  ``--truth TOPIC=ID``) and ``anchors.csv`` (with ``--anchor TOPIC=ID``), by
  :func:`uwbswarm.io.bags.read_bag`.

A bag is a ``.bag`` file, a ROS 2 bag folder or its ``metadata.yaml``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from uwbswarm.cli.common import add_format_option

__all__ = ["parse_topic_id", "register"]

_DEFAULT_PATTERN = "/uwb/tof/n_{a}/n_{b}/distance"  # = uwbswarm.io.bags.DEFAULT_TOPIC_PATTERN (kept light)


def parse_topic_id(text: str) -> tuple[str, int]:
    """``TOPIC=ID`` -> (topic, id); argparse turns the error into a usage error (exit 2)."""
    topic, sep, value = text.rpartition("=")
    if not sep or not topic:
        raise argparse.ArgumentTypeError(f"{text!r}: expected TOPIC=ID, e.g. /vrpn_client_node/uwb_01/pose=5")
    try:
        return topic, int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: the id {value!r} is not a whole number") from None


def _mapping(pairs: list[tuple[str, int]] | None, what: str) -> dict[str, int] | None:
    if not pairs:
        return None
    out: dict[str, int] = {}
    for topic, node in pairs:
        if topic in out:
            from uwbswarm.errors import ConfigError

            raise ConfigError(f"--{what} {topic} given twice (ids {out[topic]} and {node})")
        out[topic] = node
    return out


def _run_info(args: argparse.Namespace) -> int:
    from uwbswarm.io.bags import bag_info

    info = bag_info(args.bag, topic_pattern=args.topic_pattern)
    if args.format == "json":
        summary: dict[str, Any] = {
            "bag": str(info.path),
            "start_s": info.start_s,
            "end_s": info.end_s,
            "duration_s": info.duration_s,
            "messages": info.messages,
            "topics": [
                {
                    "topic": t.topic,
                    "type": t.msgtype,
                    "messages": t.messages,
                    "rate_hz": None if math.isnan(t.rate_hz) else t.rate_hz,
                    "use": t.use or None,
                }
                for t in info.topics
            ],
        }
        print(json.dumps(summary, indent=2))
        return 0
    print(f"{info.path}: {info.messages} messages, {len(info.topics)} topics, {info.duration_s:.2f} s")
    width = max((len(t.topic) for t in info.topics), default=5)
    kinds = max((len(t.msgtype) for t in info.topics), default=4)
    for t in info.topics:
        rate = "" if math.isnan(t.rate_hz) else f"{t.rate_hz:8.2f} Hz"
        use = f"  -> {t.use}" if t.use else ""
        print(f"  {t.topic:<{width}}  {t.msgtype:<{kinds}}  {t.messages:7d}  {rate:>11}{use}")
    n_links = sum(1 for t in info.topics if t.use.startswith("inter-node"))
    print(f"usable: {n_links} range topics by {args.topic_pattern!r}; pose topics for --truth / --anchor")
    return 0


def _run_convert(args: argparse.Namespace) -> int:
    from uwbswarm.io.bags import read_bag
    from uwbswarm.io.tables import write_anchors, write_table

    out = Path(args.output)
    if out.exists() and not out.is_dir():
        from uwbswarm.errors import ConfigError

        raise ConfigError(f"{out}: exists and is not a folder")
    tables = read_bag(
        args.bag,
        topic_pattern=args.topic_pattern,
        time=args.time,
        truth_topics=_mapping(args.truth, "truth"),
        anchor_topics=_mapping(args.anchor, "anchor"),
    )
    # Everything is read before anything is written: a bad bag leaves no half-written folder.
    written = [write_table(tables.inter.frame, out / "inter_ranges.csv")]
    if tables.truth is not None:
        written.append(write_table(tables.truth.frame, out / "truth.csv"))
    if tables.anchors is not None:
        written.append(write_anchors(tables.anchors, out / "anchors.csv"))
    summary = {
        "bag": str(tables.path),
        "output": [str(p) for p in written],
        "time": tables.time.value,
        "range_messages": tables.n_messages,
        "measurements": len(tables.inter.frame),
        "twins_merged": tables.n_merged,
        "without_twin": tables.n_single,
        "conflicting": tables.n_conflict,
        "truth_rows": 0 if tables.truth is None else len(tables.truth.frame),
        "anchors": 0 if tables.anchors is None else len(tables.anchors.ids),
        "stamp_offsets": [
            {"topic": t.topic, "median_s": t.median_offset_s, "all_zero": t.all_zero, "flagged": t.flagged}
            for t in tables.times
        ],
    }
    if args.format == "json":
        print(json.dumps(summary, indent=2))
        return 0
    print(
        f"wrote {', '.join(p.name for p in written)} to {out}: {tables.n_messages} range messages -> "
        f"{len(tables.inter.frame)} measurements ({tables.n_merged} twin pairs merged, "
        f"{tables.n_single} without a twin, {tables.n_conflict} conflicting); "
        f"t is the {tables.time.value} time"
    )
    for t in tables.times:
        if t.flagged:
            what = "every stamp is 0" if t.all_zero else f"median {t.median_offset_s:+.3f} s"
            print(f"  header stamps disagree with the receive time on {t.topic}: {what}")
    return 0


def register(sub: Any) -> None:
    """Add the ``bag`` subcommand and its ``info`` and ``convert`` actions."""
    parser = sub.add_parser("bag", help="ROS 1 / ROS 2 bags: what they hold, and their UWB data as tables")
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    pattern_help = "Range topics, {a} and {b} standing for the node ids (default %(default)s)"

    info = actions.add_parser("info", help="topics, types, counts, rates, duration, and what uwbswarm uses")
    info.add_argument("bag", help="a .bag file, a ROS 2 bag folder or its metadata.yaml")
    info.add_argument("--topic-pattern", default=_DEFAULT_PATTERN, help=pattern_help)
    add_format_option(info)
    info.set_defaults(func=_run_info)

    conv = actions.add_parser("convert", help="inter_ranges.csv, truth.csv and anchors.csv from a bag")
    conv.add_argument("bag", help="a .bag file, a ROS 2 bag folder or its metadata.yaml")
    conv.add_argument("-o", "--output", required=True, help="output folder")
    conv.add_argument("--topic-pattern", default=_DEFAULT_PATTERN, help=pattern_help)
    conv.add_argument(
        "--time", choices=("receive", "header"), default="receive", help="which time is t (default receive)"
    )
    conv.add_argument(
        "--truth",
        type=parse_topic_id,
        action="append",
        metavar="TOPIC=ID",
        help="a PoseStamped topic whose poses are the truth of tag ID (repeatable)",
    )
    conv.add_argument(
        "--anchor",
        type=parse_topic_id,
        action="append",
        metavar="TOPIC=ID",
        help="a constant PoseStamped topic that places anchor ID at its mean position (repeatable)",
    )
    add_format_option(conv)
    conv.set_defaults(func=_run_convert)
