"""ROS 1 and ROS 2 bags in: UWB ranges, mocap truth and static anchor poses as the tidy tables.

A bag is a ROS 1 ``.bag`` file, a ROS 2 bag folder (``metadata.yaml`` beside ``.db3`` or ``.mcap``
storage) or that folder's ``metadata.yaml``; all are read with the pure-Python ``rosbags`` package (no ROS
install; the container, its errors and ``bag info`` are in :mod:`uwbswarm.io.bagfile`). ROS 2 bags that
store no message definitions are decoded with the standard types.

==============================  ===================================================================
message type                    what it becomes
==============================  ===================================================================
``sensor_msgs/Range``           one inter-node range (``range``, m). The node ids come from the topic
                                name by a pattern: ``{a}`` and ``{b}`` stand for the two ids, the rest
                                is literal (default ``/uwb/tof/n_{a}/n_{b}/distance``).
``geometry_msgs/PoseStamped``   truth rows ``t, tag_id, x, y, z`` (m) of the topics the caller maps to
                                tag ids, or a static anchor ``anchor_id, x, y, z`` (the mean position
                                of a constant pose topic such as ``/platform_01``).
==============================  ===================================================================

Twins. A two-way range between nodes A and B is often published twice, on ``n_A/n_B`` and ``n_B/n_A``,
with the same value received a few ms apart: one measurement. Messages of the two directions pair when
each is the other's nearest by header stamp, the stamps differ by at most ``TWIN_STAMP_TOL_S``, the receive
times by at most ``TWIN_RECEIVE_TOL_S`` and the ranges are equal (float32). The pair keeps its first
receipt; a message with no twin is a measurement of its own. The inter-node table has ``node_a < node_b``.

Time. ``t`` is the receive time (s since the Unix epoch) by default, or the header stamp with
``time="header"``. Either way the reader reports, per topic, the median of header stamp minus receive
time, and flags the topics where the two disagree by more than ``STAMP_FLAG_S`` (an unsynchronised clock,
or stamps left at 0).
"""

from __future__ import annotations

import logging
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from uwbswarm.errors import ConfigError, DatasetError
from uwbswarm.io.bagfile import (
    DEFAULT_TOPIC_PATTERN,
    POSE_TYPE,
    RANGE_TYPE,
    BagInfo,
    TopicInfo,
    bag_info,
    bag_path,
    is_bag,
    open_bag,
    topic_regex,
)
from uwbswarm.io.tables import Anchors, InterRangeTable, TruthTable

__all__ = [
    "DEFAULT_TOPIC_PATTERN",
    "STAMP_FLAG_S",
    "BagInfo",
    "BagMessages",
    "BagTables",
    "LinkMerge",
    "TimeSource",
    "TopicInfo",
    "TopicTime",
    "bag_info",
    "is_bag",
    "merge_twins",
    "read_bag",
    "read_messages",
    "topic_regex",
]

log = logging.getLogger(__name__)

#: Twin stamps lie < 0.95 ms apart in the TIERS recordings, one link's successive measurements >= 2.5 ms.
TWIN_STAMP_TOL_S = 0.0015
#: Twins are received up to ~10.3 ms apart in the TIERS recordings; a loose bound.
TWIN_RECEIVE_TOL_S = 0.020
_NS = 1_000_000_000
#: A topic whose median header-minus-receive offset exceeds this (s) is flagged.
STAMP_FLAG_S = 1.0


class TimeSource(StrEnum):
    """Which time becomes ``t``: the bag's receive time or the message header stamp."""

    RECEIVE = "receive"
    HEADER = "header"

    @classmethod
    def parse(cls, value: str | TimeSource) -> TimeSource:
        """Accept the enum or its string; an unknown one lists the valid values."""
        try:
            return cls(value)
        except ValueError:
            raise ConfigError(
                f"time source {value!r} is unknown; expected one of {[m.value for m in cls]}"
            ) from None


@dataclass(frozen=True, slots=True)
class TopicTime:
    """Header stamp against receive time on one topic.

    Attributes
    ----------
    topic : str
    messages : int
    median_offset_s : float, s
        Median of header stamp minus receive time.
    all_zero : bool
        Every header stamp is 0 (a constant pose published once with no time).
    flagged : bool
        ``abs(median_offset_s) > STAMP_FLAG_S``: the stamps are not the receive clock.
    """

    topic: str
    messages: int
    median_offset_s: float
    all_zero: bool
    flagged: bool


@dataclass(frozen=True, slots=True)
class BagMessages:
    """The raw rows of the messages uwbswarm reads, in receive order.

    Attributes
    ----------
    path : Path
    ranges : DataFrame
        ``topic, src, dst, t_ns, stamp_ns, range_m``: one row per Range message; ``src``, ``dst`` are the
        ids in the topic name, ``t_ns`` the receive time and ``stamp_ns`` the header stamp (int64 ns),
        ``range_m`` float32 (m).
    poses : DataFrame
        ``topic, t_ns, stamp_ns, x, y, z``: one row per PoseStamped message of the topics asked for (m).
    """

    path: Path
    ranges: pd.DataFrame
    poses: pd.DataFrame

    def time_report(self) -> tuple[TopicTime, ...]:
        """Per topic (sorted by name), the header stamp against the receive time."""
        frames = [self.ranges[["topic", "t_ns", "stamp_ns"]], self.poses[["topic", "t_ns", "stamp_ns"]]]
        rows = pd.concat([f for f in frames if len(f)]) if any(len(f) for f in frames) else None
        if rows is None:
            return ()
        out = []
        for topic, g in rows.groupby("topic", sort=True):
            stamps = g["stamp_ns"].to_numpy(np.int64)
            median = float(np.median((stamps - g["t_ns"].to_numpy(np.int64)) * 1e-9))
            out.append(
                TopicTime(str(topic), len(g), median, bool((stamps == 0).all()), abs(median) > STAMP_FLAG_S)
            )
        return tuple(out)


@dataclass(frozen=True, slots=True)
class LinkMerge:
    """Directed range messages merged into measurements (the rule is in the module docstring).

    Attributes
    ----------
    table : DataFrame
        ``t_ns, node_a, node_b, range_m`` (int64 ns, ids with ``node_a < node_b``, float32 m), sorted by
        ``t_ns`` then the ids. ``t_ns`` is the first receipt's receive time or header stamp.
    n_messages : int
        Directed messages read.
    n_merged : int
        Twin pairs merged into one measurement each.
    n_single : int
        Messages without a twin, kept as measurements of their own.
    n_conflict : int
        Messages that matched a twin in time but not in value (kept unmerged).
    receive_gap_max_s, stamp_gap_max_s : float, s
        Largest receive-time and header-stamp difference within a merged pair.
    """

    table: pd.DataFrame
    n_messages: int
    n_merged: int
    n_single: int
    n_conflict: int
    receive_gap_max_s: float
    stamp_gap_max_s: float


@dataclass(frozen=True, slots=True)
class BagTables:
    """What :func:`read_bag` makes of a bag.

    Attributes
    ----------
    path : Path
    inter : InterRangeTable
        ``t`` (s), ``node_a < node_b``, ``range_m`` (m): one row per measurement.
    truth : TruthTable or None
        ``t, tag_id, x, y, z`` of the truth topics (None when none were asked for).
    anchors : Anchors or None
        Mean positions of the anchor topics (None when none were asked for).
    time : TimeSource
        Which time ``t`` is.
    n_messages, n_merged, n_single, n_conflict : int
        Range messages read, twin pairs merged, messages without a twin, conflicting twins.
    times : tuple of TopicTime
        Header stamp against receive time per topic read.
    """

    path: Path
    inter: InterRangeTable
    truth: TruthTable | None
    anchors: Anchors | None
    time: TimeSource
    n_messages: int
    n_merged: int
    n_single: int
    n_conflict: int
    times: tuple[TopicTime, ...]

    @property
    def flagged(self) -> tuple[str, ...]:
        """Topics whose header stamps disagree with the receive time by more than ``STAMP_FLAG_S``."""
        return tuple(t.topic for t in self.times if t.flagged)


def _stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * _NS + int(msg.header.stamp.nanosec)


def read_messages(
    path: str | Path,
    *,
    topic_pattern: str = DEFAULT_TOPIC_PATTERN,
    pose_topics: Collection[str] | None = (),
) -> BagMessages:
    """Read the Range messages of the pattern's topics and the PoseStamped messages of ``pose_topics``.

    Parameters
    ----------
    path : str or Path
        A ``.bag`` file, a ROS 2 bag folder or its ``metadata.yaml``.
    topic_pattern : str
        Range topics with ``{a}`` and ``{b}`` for the node ids.
    pose_topics : collection of str, optional
        Pose topics to read; ``None`` reads every PoseStamped topic.

    Raises
    ------
    DatasetError
        When the bag is missing or unreadable, the pattern matches no topic (the message lists the Range
        topics found), a matching topic is not ``sensor_msgs/Range``, or a pose topic is missing or of
        another type; each names the file.
    """
    bag = bag_path(path)
    regex = topic_regex(topic_pattern)
    ranges: list[tuple[str, int, int, int, int, float]] = []
    poses: list[tuple[str, int, int, float, float, float]] = []
    with open_bag(bag) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        matched = {t: m for t in types if (m := regex.match(t))}
        if not matched:
            found = sorted(t for t, ty in types.items() if ty == RANGE_TYPE)
            raise DatasetError(
                f"{bag}: topic pattern {topic_pattern!r} matches no topic; Range topics found: "
                f"{found or 'none'}"
            )
        wrong = sorted(f"{t} ({types[t]})" for t in matched if types[t] != RANGE_TYPE)
        if wrong:
            raise DatasetError(f"{bag}: topics {wrong} match {topic_pattern!r} but are not {RANGE_TYPE}")
        if pose_topics is None:
            wanted_poses = {t for t, ty in types.items() if ty == POSE_TYPE}
        else:
            wanted_poses = set(pose_topics)
            bad = sorted(t for t in wanted_poses if types.get(t) != POSE_TYPE)
            if bad:
                what = ", ".join(f"{t} ({types.get(t, 'not in the bag')})" for t in bad)
                raise DatasetError(f"{bag}: pose topics must be {POSE_TYPE}: {what}")
        ids = {t: (int(m["a"]), int(m["b"])) for t, m in matched.items()}
        conns = [c for c in reader.connections if c.topic in ids or c.topic in wanted_poses]
        for conn, t_ns, raw in reader.messages(connections=conns):
            msg: Any = reader.deserialize(raw, conn.msgtype)
            if conn.topic in ids:
                a, b = ids[conn.topic]
                ranges.append((conn.topic, a, b, t_ns, _stamp_ns(msg), msg.range))
            else:
                p = msg.pose.position
                poses.append((conn.topic, t_ns, _stamp_ns(msg), p.x, p.y, p.z))
    r = pd.DataFrame(ranges, columns=["topic", "src", "dst", "t_ns", "stamp_ns", "range_m"])
    r = r.astype({"src": np.int64, "dst": np.int64, "t_ns": np.int64, "stamp_ns": np.int64})
    r["range_m"] = r["range_m"].astype(np.float32)
    p = pd.DataFrame(poses, columns=["topic", "t_ns", "stamp_ns", "x", "y", "z"])
    p = p.astype({"t_ns": np.int64, "stamp_ns": np.int64, "x": np.float64, "y": np.float64, "z": np.float64})
    return BagMessages(bag, r, p)


def merge_twins(
    ranges: pd.DataFrame,
    *,
    stamp_tol_s: float = TWIN_STAMP_TOL_S,
    receive_tol_s: float = TWIN_RECEIVE_TOL_S,
    time: TimeSource | str = TimeSource.RECEIVE,
) -> LinkMerge:
    """Merge each link's two directed topics into one measurement per two-way range.

    Parameters
    ----------
    ranges : DataFrame
        ``src, dst, t_ns, stamp_ns, range_m`` as in :attr:`BagMessages.ranges`.
    stamp_tol_s, receive_tol_s : float, s
        Largest header-stamp and receive-time difference of twins.
    time : TimeSource or str
        Whether the output ``t_ns`` is the first receipt's receive time or its header stamp.

    Returns
    -------
    LinkMerge
    """
    use_stamp = TimeSource.parse(time) is TimeSource.HEADER
    stamp_tol, receive_tol = round(stamp_tol_s * 1e9), round(receive_tol_s * 1e9)
    parts: list[pd.DataFrame] = []
    n_merged = n_single = n_conflict = 0
    gap_receive = gap_stamp = 0
    same = ranges["src"] == ranges["dst"]
    if same.any():
        node = int(ranges.loc[same, "src"].iloc[0])
        raise DatasetError(f"a range topic names node {node} twice: a node cannot range to itself")
    lo, hi = np.minimum(ranges["src"], ranges["dst"]), np.maximum(ranges["src"], ranges["dst"])
    for (a, b), link in ranges.groupby([lo, hi], sort=True):
        fwd = link[link["src"] == a].sort_values(["stamp_ns", "t_ns"], kind="stable")
        rev = link[link["src"] == b].sort_values(["stamp_ns", "t_ns"], kind="stable")
        s_f, t_f, r_f = (fwd[c].to_numpy() for c in ("stamp_ns", "t_ns", "range_m"))
        s_r, t_r, r_r = (rev[c].to_numpy() for c in ("stamp_ns", "t_ns", "range_m"))
        pair = np.zeros(len(fwd), dtype=bool)
        j = np.zeros(len(fwd), dtype=np.intp)  # fwd message i pairs with rev message j[i] where pair[i]
        if len(fwd) and len(rev):
            j, i_of_j = _nearest(s_f, s_r), _nearest(s_r, s_f)
            pair = (
                (i_of_j[j] == np.arange(len(fwd)))
                & (np.abs(s_f - s_r[j]) <= stamp_tol)
                & (np.abs(t_f - t_r[j]) <= receive_tol)
            )
            n_conflict += 2 * int(np.sum(pair & (r_f != r_r[j])))
            pair &= r_f == r_r[j]
        if pair.any():
            gap_receive = max(gap_receive, int(np.abs(t_f[pair] - t_r[j[pair]]).max()))
            gap_stamp = max(gap_stamp, int(np.abs(s_f[pair] - s_r[j[pair]]).max()))
        # The pair keeps its first receipt: its receive time, or that message's header stamp.
        rev_first = pair & (t_r[j] < t_f) if len(rev) else pair
        if use_stamp:
            first = np.where(rev_first, s_r[j] if len(rev) else s_f, s_f)
        else:
            first = np.where(rev_first, t_r[j] if len(rev) else t_f, t_f)
        rev_alone = np.ones(len(rev), dtype=bool)
        rev_alone[j[pair]] = False
        n_merged += int(pair.sum())
        n_single += int((~pair).sum() + rev_alone.sum())
        parts.append(
            pd.DataFrame(
                {
                    "t_ns": np.concatenate([first, (s_r if use_stamp else t_r)[rev_alone]]).astype(np.int64),
                    "node_a": np.int64(a),
                    "node_b": np.int64(b),
                    "range_m": np.concatenate([r_f, r_r[rev_alone]]).astype(np.float32),
                }
            )
        )
    n_single -= n_conflict  # those matched in time were counted as unpaired above
    columns = ["t_ns", "node_a", "node_b", "range_m"]
    if parts:
        table = pd.concat(parts, ignore_index=True)
    else:
        table = pd.DataFrame(
            {c: np.zeros(0, np.int64) for c in columns[:3]} | {"range_m": np.zeros(0, np.float32)}
        )
    table = table.sort_values(["t_ns", "node_a", "node_b"], kind="stable", ignore_index=True)
    return LinkMerge(
        table[columns], len(ranges), n_merged, n_single, n_conflict, gap_receive * 1e-9, gap_stamp * 1e-9
    )


def _nearest(src: np.ndarray[Any, Any], ref: np.ndarray[Any, Any]) -> np.ndarray[Any, Any]:
    """Index into sorted, non-empty ``ref`` of the value nearest each ``src`` value (ties to the earlier)."""
    k = np.searchsorted(ref, src)
    left, right = np.clip(k - 1, 0, len(ref) - 1), np.clip(k, 0, len(ref) - 1)
    return np.where(np.abs(src - ref[left]) <= np.abs(ref[right] - src), left, right)


def _seconds(t_ns: pd.Series) -> np.ndarray[Any, np.dtype[np.float64]]:
    t = t_ns.to_numpy(np.int64)
    # Whole seconds and the rest apart: the float is the nearest to the exact decimal time.
    seconds: np.ndarray[Any, np.dtype[np.float64]] = (t // _NS).astype(np.float64) + (t % _NS) * 1e-9
    return seconds


def read_bag(
    path: str | Path,
    *,
    topic_pattern: str = DEFAULT_TOPIC_PATTERN,
    time: TimeSource | str = TimeSource.RECEIVE,
    truth_topics: Mapping[str, int] | None = None,
    anchor_topics: Mapping[str, int] | None = None,
    anchor_spread_m: float = 0.05,
) -> BagTables:
    """Read a bag's inter-node ranges (twins merged), truth and static anchors as the tidy tables.

    Parameters
    ----------
    path : str or Path
        A ROS 1 ``.bag`` file, a ROS 2 bag folder or its ``metadata.yaml``.
    topic_pattern : str
        Range topics, ``{a}`` and ``{b}`` standing for the node ids.
    time : {"receive", "header"}
        Which time becomes ``t`` (s).
    truth_topics : mapping of str to int, optional
        PoseStamped topic -> tag id of its truth rows.
    anchor_topics : mapping of str to int, optional
        Constant PoseStamped topic -> anchor id; the anchor sits at the mean position.
    anchor_spread_m : float, m
        Largest spread (max - min, any axis) an anchor topic may have.

    Raises
    ------
    DatasetError
        See :func:`read_messages`; also an anchor topic that moves more than ``anchor_spread_m``.
    """
    source = TimeSource.parse(time)
    truth_map = dict(truth_topics or {})
    anchor_map = dict(anchor_topics or {})
    msgs = read_messages(path, topic_pattern=topic_pattern, pose_topics=[*truth_map, *anchor_map])
    merge = merge_twins(msgs.ranges, time=source)
    inter = InterRangeTable.from_frame(
        pd.DataFrame(
            {
                "t": _seconds(merge.table["t_ns"]),
                "node_a": merge.table["node_a"],
                "node_b": merge.table["node_b"],
                "range_m": merge.table["range_m"].astype(np.float64),
            }
        ),
        source=str(msgs.path),
    )
    poses = msgs.poses
    truth = None
    if truth_map:
        sel = poses[poses["topic"].isin(list(truth_map))]
        key = "stamp_ns" if source is TimeSource.HEADER else "t_ns"
        sel = sel.assign(tag_id=sel["topic"].map(truth_map).astype(np.int64), t_key=sel[key])
        sel = sel.sort_values(["t_key", "tag_id"], kind="stable", ignore_index=True)
        frame = pd.DataFrame({"t": _seconds(sel["t_key"]), "tag_id": sel["tag_id"]})
        truth = TruthTable.from_frame(frame.assign(x=sel["x"], y=sel["y"], z=sel["z"]), source=str(msgs.path))
    anchors = None
    if anchor_map:
        rows = []
        for topic, anchor_id in sorted(anchor_map.items(), key=lambda kv: kv[1]):
            xyz = poses.loc[poses["topic"] == topic, ["x", "y", "z"]].to_numpy(np.float64)
            if len(xyz) == 0:
                raise DatasetError(f"{msgs.path}: anchor topic {topic} has no messages")
            spread = float(np.ptp(xyz, axis=0).max())
            if spread > anchor_spread_m:
                raise DatasetError(
                    f"{msgs.path}: anchor topic {topic} moves {spread:.3f} m (> {anchor_spread_m} m): "
                    "not a static anchor"
                )
            # A constant topic keeps its exact value (a float mean of equal values can be an ulp off).
            rows.append((anchor_id, *(xyz[0] if spread == 0 else xyz.mean(axis=0))))
        anchors = Anchors.from_frame(pd.DataFrame(rows, columns=["anchor_id", "x", "y", "z"]), str(msgs.path))
    times = msgs.time_report()
    for t in times:
        if t.flagged:
            log.info(
                "%s: %s header stamps are %+.3f s off the receive time", msgs.path, t.topic, t.median_offset_s
            )
    return BagTables(
        path=msgs.path,
        inter=inter,
        truth=truth,
        anchors=anchors,
        time=source,
        n_messages=merge.n_messages,
        n_merged=merge.n_merged,
        n_single=merge.n_single,
        n_conflict=merge.n_conflict,
        times=times,
    )
