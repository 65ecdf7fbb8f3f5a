"""``uwbswarm bag``: what a ROS 1 / ROS 2 bag holds, and its UWB ranges, truth and anchors as tables.

- ``uwbswarm bag info BAG`` lists topics, types, counts, rates and the time span, and which topics uwbswarm
  can use and as what;
- ``uwbswarm bag convert BAG -o DIR [--map map.toml]`` writes ``ranges.csv`` (anchor ranges: the Range
  links between a named anchor and another node, and nlink_parser anchor ranges), ``inter_ranges.csv`` (the
  other Range links, twins merged, and the nlink_parser inter-node rows), ``truth.csv`` (``--truth
  SOURCE=ID`` or the mapping's tags), ``anchors.csv`` (static anchors), ``anchor_tracks.csv`` (moving
  anchors) and ``platform.csv`` (the mapping's platform pose), by :func:`uwbswarm.io.bags.read_bag`.

A Range link's two node ids are its two radios, so once anchors are named (``--anchor TOPIC=ID``, the
mapping's ``[anchors]`` or ``[platform]``) the tables split the links as ``solve --ranges BAG`` does
(:func:`uwbswarm.pipeline.inputs.split_inter`): anchor-tag links are the tag's anchor ranges, tag-tag and
anchor-anchor links stay inter-node. An nlink_parser bag numbers its anchors and its tags apart, so its
inter-node rows are not split.

A bag is a ``.bag`` file, a ROS 2 bag folder or its ``metadata.yaml``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from uwbswarm.cli.common import add_format_option

if TYPE_CHECKING:  # the work's imports are inside the functions, so that --help starts at once
    import pandas as pd

    from uwbswarm.io.bags import BagTables
    from uwbswarm.io.tables import TruthTable

__all__ = [
    "add_bag_options",
    "parse_topic_id",
    "read_bag_args",
    "register",
    "split_bag_spec",
    "truth_from_bag",
]

_DEFAULT_PATTERN = "/uwb/tof/n_{a}/n_{b}/distance"  # = uwbswarm.io.bags.DEFAULT_TOPIC_PATTERN (kept light)
# Truth ids of pose sources whose tag is not stated, until their nearest tag is found (no tag id is this big).
_UNNAMED_ID = 2**52


def parse_topic_id(text: str) -> tuple[str, int]:
    """``TOPIC=ID`` -> (topic, id); argparse turns the error into a usage error (exit 2)."""
    topic, sep, value = text.rpartition("=")
    if "," in text and sep:  # ROS names hold no comma: a list, as evaluate --truth BAG:A=1,B=2 takes
        raise argparse.ArgumentTypeError(
            f"{text!r}: one TOPIC=ID per option; repeat it (--truth /a/pose=1 --truth /b/pose=2)"
        )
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
            "damage": info.damage or None,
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
    n_nlink = sum(1 for t in info.topics if t.use.startswith("LinkTrack"))
    print(
        f"usable: {n_links} range topics by {args.topic_pattern!r}, {n_nlink} nlink_parser topics; pose "
        "topics for --truth / --anchor (a tf frame as TOPIC:FRAME)"
    )
    if info.damage:
        print(f"damaged: {info.damage}")
    return 0


def read_bag_args(
    args: argparse.Namespace, bag: str | None = None, *, poses_only: bool = False, need_ranges: bool = True
) -> BagTables:
    """``read_bag`` with the bag options of a command line (``--map``, ``--topic-pattern``, ``--time``);
    ``poses_only``: its pose sources alone (a truth needs no UWB topic); ``need_ranges`` False: a bag
    without UWB topics gives its pose sources alone."""
    from uwbswarm.io.bagmap import read_bag_map
    from uwbswarm.io.bags import read_bag

    mapping = read_bag_map(args.map) if getattr(args, "map", None) else None
    return read_bag(
        bag or args.bag,
        topic_pattern=getattr(args, "topic_pattern", None),
        time=getattr(args, "time", None),
        truth_topics=_mapping(getattr(args, "truth", None), "truth"),
        anchor_topics=_mapping(getattr(args, "anchor", None), "anchor"),
        mapping=mapping,
        poses_only=poses_only,
        need_ranges=need_ranges,
    )


def _split_anchor_links(tables: BagTables) -> tuple[pd.DataFrame | None, pd.DataFrame | None, int]:
    """The rows of ``inter_ranges.csv`` and of ``ranges.csv`` (None for none), and how many Range links
    became anchor ranges: with anchors named, a link between an anchor (a static one or a moving one) and
    another node is that node's anchor range (``t, tag_id, anchor_id, range_m``), as ``solve`` takes it."""
    import numpy as np
    import pandas as pd

    from uwbswarm.pipeline.inputs import split_inter

    inter = tables.inter.frame
    ranges = None if tables.ranges is None else tables.ranges.frame
    ids = set() if tables.anchors is None else set(tables.anchors.ids.tolist())
    if tables.anchor_tracks is not None:
        ids |= set(tables.anchor_tracks["anchor_id"].tolist())
    if ranges is not None:
        ids -= set(ranges["tag_id"].tolist())  # a node that ranges as a tag is not an anchor (solve's rule)
    if not ids or not len(inter) or tables.n_nlink:
        return (inter if len(inter) else None), ranges, 0
    links, tag_tag, pairs = split_inter(inter, np.array(sorted(ids), np.int64))
    rest = pd.concat([f for f in (tag_tag, pairs) if f is not None and len(f)] or [inter.iloc[:0]])
    rest = rest.sort_values("t", kind="stable", ignore_index=True)
    if not len(links):
        return (rest if len(rest) else None), ranges, 0
    from uwbswarm.io.tables import RangeTable

    anchor = RangeTable.from_frame(links[["t", "tag_id", "anchor_id", "range_m"]], source=str(tables.path))
    return (rest if len(rest) else None), anchor.frame, len(links)


def _run_convert(args: argparse.Namespace) -> int:
    from uwbswarm.io.tables import write_table

    out = Path(args.output)
    if out.exists() and not out.is_dir():
        from uwbswarm.errors import ConfigError

        raise ConfigError(f"{out}: exists and is not a folder")
    own: dict[str, int] = {}
    if not (args.truth or args.anchor or args.map or args.topic_pattern):
        from uwbswarm.io.bag_estimates import estimate_truth_topics

        # A bag of uwbswarm's estimates alone (solve -o fixes.bag) names its tags in its topics: those are
        # its truth (it failed with "topic pattern ... matches no topic").
        own = estimate_truth_topics(args.bag)
        if own:
            args = argparse.Namespace(**{**vars(args), "truth": list(own.items())})
    tables = read_bag_args(args, need_ranges=False)
    # Everything is read before anything is written, and the files go in together: a bad bag or a failed
    # write leaves the folder as it was.
    from uwbswarm.io.outputs import write_folder

    inter, ranges, n_links = _split_anchor_links(tables)
    # Every table bag convert writes, under its name; None where the bag has none (a mocap-only bag has no
    # range to write).
    frames = {
        "ranges.csv": ranges,
        "inter_ranges.csv": inter,
        "truth.csv": None if tables.truth is None else tables.truth.frame,
        "anchors.csv": None if tables.anchors is None else tables.anchors.to_frame(),
        "anchor_tracks.csv": tables.anchor_tracks,
        "platform.csv": tables.platform,
    }

    def write(tmp: Path) -> list[Path]:
        return [write_table(frame, tmp / name) for name, frame in frames.items() if frame is not None]

    written = list(write_folder(out, write))
    # Tables of an earlier conversion into the same folder stay (nothing is deleted), but are named: beside
    # this bag's tables they would read as its own.
    stale = sorted(
        name for name in frames if (out / name).is_file() and name not in {p.name for p in written}
    )
    if stale:
        print(
            f"{out}: also holds {', '.join(stale)}, not from this bag (an earlier conversion?); remove "
            f"{'them' if len(stale) > 1 else 'it'} or convert into an empty folder",
            file=sys.stderr,
        )
    said = (
        "truth from the bag's estimate topics: "
        + ", ".join(f"{topic} -> tag {tag}" for topic, tag in own.items())
        + " (--truth TOPIC=ID names others)"
        if own
        else ""
    )
    summary = {
        "bag": str(tables.path),
        "output": [str(p) for p in written],
        "notes": [said] if said else [],
        "time": tables.time.value,
        "range_messages": tables.n_messages,
        "measurements": len(tables.inter.frame),
        "twins_merged": tables.n_merged,
        "without_twin": tables.n_single,
        "conflicting": tables.n_conflict,
        "nlink_messages": tables.n_nlink,
        "anchor_ranges": 0 if ranges is None else len(ranges),
        "anchor_links": n_links,
        "truth_rows": 0 if tables.truth is None else len(tables.truth.frame),
        "anchors": 0 if tables.anchors is None else len(tables.anchors.ids),
        "moving_anchors": 0
        if tables.anchor_tracks is None
        else int(tables.anchor_tracks["anchor_id"].nunique()),
        "stamp_offsets": [
            {"topic": t.topic, "median_s": t.median_offset_s, "all_zero": t.all_zero, "flagged": t.flagged}
            for t in tables.times
        ],
    }
    if args.format == "json":
        print(json.dumps(summary, indent=2))
        return 0
    nlink = f", {tables.n_nlink} nlink_parser messages" if tables.n_nlink else ""
    print(
        f"wrote {', '.join(p.name for p in written)} to {out}: {tables.n_messages} range messages -> "
        f"{len(tables.inter.frame)} measurements ({tables.n_merged} twin pairs merged, "
        f"{tables.n_single} without a twin, {tables.n_conflict} conflicting){nlink}; "
        f"t is the {tables.time.value} time"
    )
    if n_links:
        rest = (
            f", {len(inter)} between two tags or two anchors (inter_ranges.csv)" if inter is not None else ""
        )
        print(f"  {n_links} of them between an anchor and a tag (ranges.csv){rest}")
    # One line per kind of disagreement (a recording's clock offset is shared by all its topics).
    groups: dict[str, list[str]] = {}
    for t in tables.times:
        if t.flagged:
            what = "every stamp is 0" if t.all_zero else f"median {t.median_offset_s:+.1f} s"
            groups.setdefault(what, []).append(t.topic)
    for what, topics in groups.items():
        shown = ", ".join(topics[:3]) + (f" and {len(topics) - 3} more" if len(topics) > 3 else "")
        print(f"  header stamps disagree with the receive time on {shown}: {what}")
    if said:
        print(f"  {said}")
    return 0


def split_bag_spec(text: str) -> tuple[str, str]:
    """``BAG[:SOURCE...]`` -> (bag, rest): the bag path ends where the first pose topic (``:/``) begins."""
    at = text.find(":/")
    return (text, "") if at < 0 else (text[:at], text[at + 1 :])


def truth_from_bag(
    text: str,
    args: argparse.Namespace,
    tag_ids: list[int],
    estimates: dict[int, tuple[Any, Any]] | None = None,
) -> tuple[TruthTable, list[str]]:
    """The truth table of ``BAG:SOURCE[=ID][,SOURCE=ID...]``, or of ``BAG`` with the ``--map``'s tags, and
    what was inferred.

    A source without ``=ID`` is the truth of the one tag in ``tag_ids`` (the estimates' tags); with several,
    of the tag whose estimates (``estimates``: tag id -> (t, positions)) lie clearly nearest to it
    (:func:`uwbswarm.analysis.align.truth_owners`); without a clear one it is an error. Either is said in
    the notes, with the estimates' distance from it.
    """
    from uwbswarm.errors import ConfigError

    bag, rest = split_bag_spec(text)
    truth: dict[str, int] = {}
    unnamed: list[str] = []
    for part in filter(None, rest.split(",")):
        source, sep, _ = part.partition("=")  # topics and frames hold no '='
        if sep:
            truth[source] = parse_topic_id(part)[1]
        else:
            unnamed.append(source)
    # Sources of no stated tag are read under ids no tag has, then given to their nearest tag.
    spare = {source: _UNNAMED_ID + i for i, source in enumerate(unnamed)}
    ns = argparse.Namespace(
        **{**vars(args), "truth": [*truth.items(), *spare.items()] or None, "anchor": None}
    )
    tables = read_bag_args(ns, bag, poses_only=True)
    if tables.truth is None:
        raise ConfigError(
            f"--truth {text}: name a pose source (BAG:/vrpn_client_node/uwb_01/pose) or give --map"
        )
    if not spare:
        return tables.truth, []
    import numpy as np

    from uwbswarm.analysis.align import OWNER_SHARE, truth_owners
    from uwbswarm.io.tables import TruthTable

    frame = tables.truth.frame
    poses = {}
    for source, i in spare.items():
        rows = frame[frame["tag_id"] == i]
        poses[source] = (rows["t"].to_numpy(), rows[["x", "y", "z"]].to_numpy())
    owners, found = truth_owners(poses, estimates or {})
    notes = []
    for source in unnamed:
        if len(tag_ids) == 1:  # the one tag's, whatever its distance, which is said
            owners[source] = tag_ids[0]
            d = found[source].get(tag_ids[0], (float("nan"), 0.0))[0]
            far = (
                f"its estimates lie a median {d:.2f} m from it"
                if np.isfinite(d)
                else "no estimate at its times"
            )
            notes.append(
                f"truth {source} taken as tag {tag_ids[0]}'s, the fixes' only tag ({far}; SOURCE=ID "
                "states it)"
            )
            continue
        said = "; ".join(
            f"tag {t}: nearest at {100 * share:.0f} % of the times, median {d:.2f} m"
            for t, (d, share) in sorted(found[source].items())
            if np.isfinite(d)
        )
        if source not in owners:
            raise ConfigError(
                f"--truth {text}: say whose truth {source} is (SOURCE=ID); the estimates hold tags "
                f"{tag_ids} and none is clearly its ({said or 'no estimate at its times'}; a tag is taken "
                f"when its estimate is the nearest at {100 * OWNER_SHARE:.0f} % of the times)"
            )
        notes.append(f"truth {source} taken as tag {owners[source]}'s ({said}; SOURCE=ID states it)")
    renamed = frame["tag_id"].replace({spare[s]: owners[s] for s in unnamed})
    return TruthTable.from_frame(frame.assign(tag_id=renamed)), notes


def add_bag_options(parser: argparse.ArgumentParser, *, pattern_default: str | None = None) -> None:
    """``--map``, ``--topic-pattern`` and ``--time``: how a bag given as input is read."""
    parser.add_argument(
        "--map",
        default=None,
        help="a bag's node roles and pose sources (.toml or .csv; see uwbswarm.io.bagmap)",
    )
    parser.add_argument(
        "--topic-pattern",
        default=pattern_default,
        help=f"a bag's Range topics, {{a}} and {{b}} standing for the node ids (default {_DEFAULT_PATTERN})",
    )
    parser.add_argument(
        "--time",
        choices=("receive", "header"),
        default=None,
        help="a bag's time: receive (default) or header",
    )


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

    conv = actions.add_parser(
        "convert", help="inter_ranges.csv, ranges.csv, truth.csv, anchors.csv and anchor tracks from a bag"
    )
    conv.add_argument("bag", help="a .bag file, a ROS 2 bag folder or its metadata.yaml")
    conv.add_argument("-o", "--output", required=True, help="output folder")
    add_bag_options(conv)
    conv.add_argument(
        "--truth",
        type=parse_topic_id,
        action="append",
        metavar="TOPIC=ID",
        help="a pose source (PoseStamped, PoseWithCovarianceStamped, Odometry topic or TOPIC:FRAME of /tf) "
        "whose poses are the truth of tag ID (repeatable)",
    )
    conv.add_argument(
        "--anchor",
        type=parse_topic_id,
        action="append",
        metavar="TOPIC=ID",
        help="a pose source that places anchor ID: static at its mean position, else moving (repeatable)",
    )
    add_format_option(conv)
    conv.set_defaults(func=_run_convert)
