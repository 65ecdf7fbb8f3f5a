"""Reading a bag's messages in columns: the UWB ranges, the nlink_parser frames and the pose sources.

The read plan (:class:`_Plan`) decides which topics are read as raw columns (Range and pose topics, from the
container's own index: :mod:`uwbswarm.io.bagcols`, :mod:`uwbswarm.io.bagmcap`) and which message by message
through ``rosbags`` (``/tf``, nlink_parser); :func:`read_messages` returns them as :class:`BagMessages`, and
:func:`uwbswarm.io.bags.read_bag` turns those into the tidy tables. A ROS 1 bag without its index (a recording
that did not close, or a copy cut short), which rosbags refuses, is read from its chunks
(:mod:`uwbswarm.io.bag_recover`), every topic from its raw payloads.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pandas as pd

from uwbswarm.errors import ConfigError, DatasetError
from uwbswarm.io.bag_nlink import NLINK_RANGE_TYPES, register_nlink
from uwbswarm.io.bagcols import (
    NS_PER_S,
    RawMessages,
    Ros1Index,
    Sqlite2Index,
    decode_columns,
    raw_messages,
)
from uwbswarm.io.bagfile import (
    DEFAULT_TOPIC_PATTERN,
    POSE_TYPE,
    POSE_TYPES,
    RANGE_TYPE,
    TF_TYPE,
    bag_path,
    open_bag,
    topic_regex,
)
from uwbswarm.io.bagmcap import McapIndex

__all__ = [
    "STAMP_FLAG_S",
    "BagMessages",
    "TopicTime",
    "bag_index",
    "deserialized",
    "pose_source",
    "read_messages",
    "ros1_index",
]

log = logging.getLogger(__name__)

#: A topic whose median header-minus-receive offset exceeds this (s) is flagged.
STAMP_FLAG_S = 1.0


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


@dataclass(frozen=True, slots=True, eq=False)
class _NlinkMessages:
    """Deserialised ``nlink_parser`` messages in receive order: (msgtype, message), receive ns, topic."""

    messages: list[tuple[str, Any]]
    t_ns: np.ndarray[Any, np.dtype[np.int64]]
    topics: list[str]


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
        ``source, t_ns, stamp_ns, x, y, z, qx, qy, qz, qw``: one row per pose of the sources asked for
        (m; unit quaternion, x y z w); ``source`` is the topic, or ``TOPIC:FRAME`` for a tf frame.
    nlink : _NlinkMessages
        The ``nlink_parser`` LinkTrack messages.
    """

    path: Path
    ranges: pd.DataFrame
    poses: pd.DataFrame
    nlink: _NlinkMessages

    def time_report(self) -> tuple[TopicTime, ...]:
        """Per topic or pose source (sorted by name), the header stamp against the receive time."""
        frames = [
            self.ranges[["topic", "t_ns", "stamp_ns"]],
            self.poses[["source", "t_ns", "stamp_ns"]].rename(columns={"source": "topic"}),
        ]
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


def _stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * NS_PER_S + int(msg.header.stamp.nanosec)


def pose_source(text: str) -> tuple[str, str]:
    """``TOPIC`` or ``TOPIC:FRAME`` (a frame of a /tf topic) -> (topic, frame); frame is '' for a topic."""
    topic, sep, frame = text.partition(":")
    if not topic.startswith("/") or (sep and not frame):
        raise ConfigError(
            f"pose source {text!r}: expected a topic (/vrpn_client_node/uwb_01/pose) or a tf topic and "
            "child frame (/tf:base_link)"
        )
    return topic, frame


_POSE_COLUMNS = ["source", "t_ns", "stamp_ns", "x", "y", "z", "qx", "qy", "qz", "qw"]


def read_messages(
    path: str | Path,
    *,
    topic_pattern: str | None = None,
    pose_topics: Collection[str] | None = (),
    poses_only: bool = False,
    need_ranges: bool = True,
) -> BagMessages:
    """Read the bag's UWB messages and the poses asked for, in columns.

    Parameters
    ----------
    path : str or Path
        A ``.bag`` file, a ROS 2 bag folder or its ``metadata.yaml``.
    topic_pattern : str, optional
        Range topics with ``{a}`` and ``{b}`` for the node ids. Default :data:`DEFAULT_TOPIC_PATTERN`,
        which may then match nothing when the bag holds ``nlink_parser`` topics; a pattern given must match.
    pose_topics : collection of str, optional
        Pose sources to read (:func:`pose_source`): PoseStamped, PoseWithCovarianceStamped or Odometry
        topics, or ``/tf:FRAME``; ``None`` reads every PoseStamped topic.
    poses_only : bool
        Read the poses alone (a truth source): the bag need hold no UWB topic.
    need_ranges : bool
        Whether a bag without any UWB topic (no Range, no nlink_parser topic, no pattern given) is an error;
        else its poses are read and no range.

    Raises
    ------
    DatasetError
        When the bag is missing or unreadable, it holds no UWB topic (the message lists the Range topics
        found), a matching topic is not ``sensor_msgs/Range``, or a pose source is missing or of another
        type; each names the file and the topic.
    """
    bag = bag_path(path)
    # The index is read as arrays, and rosbags opens the bag only for the messages read one by one.
    index = bag_index(bag)
    if index is not None:
        plan = _Plan.make(bag, index.topics, topic_pattern, pose_topics, poses_only, need_ranges)
        raw = index.raw([t.topic for t in plan.columns])
        if raw is not None and not plan.slow:
            return _messages(bag, plan, raw, [])
        if isinstance(index, Ros1Index) and index.damage:  # rosbags refuses it: decoded here
            slow = deserialized(index, sorted(plan.slow))
            if raw is None or slow is None:
                raise DatasetError(f"{bag}: its recovered messages do not have their record layout")
            return _messages(bag, plan, raw, slow)
    with open_bag(bag) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        plan = _Plan.make(bag, types, topic_pattern, pose_topics, poses_only, need_ranges)
        if index is None or raw is None:
            by_topic = {c.topic: c for c in reader.connections}
            raw = raw_messages(reader, [by_topic[t.topic] for t in plan.columns])
        slow_conns = [c for c in reader.connections if c.topic in plan.slow]
        slow = [
            (conn.topic, conn.msgtype, t_ns, _deserialize(reader, bag, conn, data))
            for conn, t_ns, data in (reader.messages(connections=slow_conns) if slow_conns else ())
        ]
    return _messages(bag, plan, raw, slow)


class _Topic(NamedTuple):
    topic: str
    msgtype: str


@dataclass(frozen=True, slots=True)
class _Plan:
    """Which topics a read takes, and how: in columns, or message by message (tf, nlink_parser)."""

    ids: dict[str, tuple[int, int]]
    columns: list[_Topic]
    slow: set[str]
    tf_frames: set[tuple[str, str]]

    @classmethod
    def make(
        cls,
        bag: Path,
        types: Mapping[str, str],
        topic_pattern: str | None,
        pose_topics: Collection[str] | None,
        poses_only: bool = False,
        need_ranges: bool = True,
    ) -> _Plan:
        regex = topic_regex(topic_pattern or DEFAULT_TOPIC_PATTERN)
        matched = {} if poses_only else {t: m for t in types if (m := regex.match(t))}
        nlink = [] if poses_only else sorted(t for t, ty in types.items() if ty in NLINK_RANGE_TYPES)
        found = sorted(t for t, ty in types.items() if ty == RANGE_TYPE)
        # Without need_ranges only a bag with no UWB topic at all reads as poses alone: a pattern given, or
        # Range topics it misses, is still the user's mistake.
        no_uwb = not found and not nlink and topic_pattern is None
        ranges_asked = not poses_only and (need_ranges or not no_uwb)
        if not matched and ranges_asked and (topic_pattern is not None or not nlink):
            poses = sorted(t for t, ty in types.items() if ty in POSE_TYPES or ty == TF_TYPE)
            # A bag of poses alone (mocap, or estimates): what it holds, and how it is read.
            hint = (
                f"; pose topics found: {', '.join(poses[:8])}{' ...' if len(poses) > 8 else ''} (a bag of "
                "poses alone is read as truth with --truth TOPIC=ID)"
                if poses and not found and not nlink
                else ""
            )
            raise DatasetError(
                f"{bag}: topic pattern {topic_pattern or DEFAULT_TOPIC_PATTERN!r} matches no topic; Range "
                f"topics found: {found or 'none'}; nlink_parser topics found: {nlink or 'none'}{hint}"
            )
        wrong = sorted(f"{t} ({types[t]})" for t in matched if types[t] != RANGE_TYPE)
        if wrong:
            raise DatasetError(f"{bag}: topics {wrong} match {topic_pattern!r} but are not {RANGE_TYPE}")
        sources = _pose_sources(bag, types, pose_topics)
        ids = {t: (int(m["a"]), int(m["b"])) for t, m in matched.items()}
        columns = sorted({*ids, *(t for t, f in sources if not f)})
        tf_frames = {(t, f) for t, f in sources if f}
        slow = {t for t, _ in tf_frames} | set(nlink)
        return cls(ids, [_Topic(t, types[t]) for t in columns], slow, tf_frames)


def _messages(bag: Path, plan: _Plan, raw: RawMessages, slow: list[tuple[str, str, int, Any]]) -> BagMessages:
    """The tables of a read: the column topics from ``raw``, the others from their deserialised messages."""
    ranges = _range_rows(bag, raw, plan.columns, plan.ids)
    poses = [
        _pose_rows(bag, raw, plan.columns, k) for k, c in enumerate(plan.columns) if c.topic not in plan.ids
    ]
    nlink_rows: list[tuple[str, Any]] = []
    nlink_t: list[int] = []
    nlink_topic: list[str] = []
    tf_rows: list[tuple[str, int, int, float, float, float, float, float, float, float]] = []
    seen_frames: set[str] = set()
    for topic, msgtype, t_ns, msg in slow:
        if msgtype in NLINK_RANGE_TYPES:
            nlink_rows.append((msgtype, msg))
            nlink_t.append(t_ns)
            nlink_topic.append(topic)
            continue
        for tf in msg.transforms:
            seen_frames.add(f"{topic}:{tf.child_frame_id}")
            if (topic, tf.child_frame_id) in plan.tf_frames:
                tr, q = tf.transform.translation, tf.transform.rotation
                source = f"{topic}:{tf.child_frame_id}"
                tf_rows.append((source, t_ns, _stamp_ns(tf), tr.x, tr.y, tr.z, q.x, q.y, q.z, q.w))
    tf_frame = pd.DataFrame(tf_rows, columns=_POSE_COLUMNS)
    missing = sorted(f"{t}:{f}" for t, f in plan.tf_frames if not (tf_frame["source"] == f"{t}:{f}").any())
    if missing:
        listed = ", ".join(sorted(seen_frames)[:12]) + (" ..." if len(seen_frames) > 12 else "")
        raise DatasetError(
            f"{bag}: no transform to the frame(s) {', '.join(missing)} on their tf topic; the frames it "
            f"has: {listed or 'none'}"
        )
    pose_table = pd.concat([*poses, tf_frame], ignore_index=True) if poses or len(tf_frame) else tf_frame
    pose_table = pose_table.astype({"t_ns": np.int64, "stamp_ns": np.int64}).sort_values(
        ["t_ns"], kind="stable", ignore_index=True
    )
    return BagMessages(
        bag, ranges, pose_table, _NlinkMessages(nlink_rows, np.asarray(nlink_t, np.int64), nlink_topic)
    )


def bag_index(bag: Path) -> Ros1Index | Sqlite2Index | McapIndex | None:
    """The container's index read as arrays (:mod:`.bagcols`, :mod:`.bagmcap`; a ROS 1 bag's as
    :func:`ros1_index` gives it), or None for a container those do not read (rosbags then does)."""
    return ros1_index(bag) if bag.is_file() else (Sqlite2Index.read(bag) or McapIndex.read(bag))


def ros1_index(bag: Path) -> Ros1Index | None:
    """A ROS 1 bag's index: its own, or rebuilt from its chunks when it has none or was cut short (said as a
    warning, with what was lost: :mod:`uwbswarm.io.bag_recover`); None to leave the bag to rosbags."""
    index = Ros1Index.read(bag)
    if index is not None:
        return index
    from uwbswarm.io.bag_recover import recover_ros1

    index = recover_ros1(bag)
    if index is not None:
        if not len(index.time):
            raise DatasetError(f"{index.damage}: nothing to read")
        log.warning("%s", index.damage)
    return index


def deserialized(
    index: Ros1Index | Sqlite2Index | McapIndex, topics: list[str]
) -> list[tuple[str, str, int, Any]] | None:
    """(topic, type, receive ns, message) of ``topics`` in receive order, deserialised from the index's
    payloads with the standard types and nlink_parser's: for a bag rosbags cannot open (recovered), and for
    the few messages of an estimate bag. None when the index cannot give the payloads."""
    from rosbags.typesys import Stores, get_typestore

    raw = index.raw(topics)
    if raw is None:
        return None
    store = get_typestore(Stores.ROS2_FOXY if raw.cdr else Stores.ROS1_NOETIC)
    register_nlink(store)
    if isinstance(index, Ros1Index) and index.definitions:
        store = _own_types(index, {index.topics[t] for t in topics}, store)
    decode = store.deserialize_cdr if raw.cdr else store.deserialize_ros1
    out = []
    for t_ns, k, start, size in zip(raw.t_ns, raw.conn, raw.start, raw.size, strict=True):
        topic = topics[int(k)]
        msgtype = index.topics[topic]
        try:
            msg = decode(raw.buf[start : start + size].tobytes(), msgtype)
        except (KeyError, ValueError, IndexError, struct.error) as err:
            raise DatasetError(f"{index.path}: cannot decode a {msgtype} message on {topic}: {err}") from err
        out.append((topic, msgtype, int(t_ns), msg))
    return out


def _own_types(index: Ros1Index, msgtypes: set[str], standard: Any) -> Any:
    """A type store with the bag's own definitions of ``msgtypes`` (its connection records), as rosbags
    registers them for an intact bag, each checked against the md5sum the bag gives. A type whose
    definition the bag lost keeps the standard one (or nlink_parser's)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    from rosbags.typesys.base import TypesysError

    store = get_typestore(Stores.EMPTY)
    types: dict[str, Any] = {}
    for msgtype in sorted(msgtypes & set(index.definitions)):
        text, _md5 = index.definitions[msgtype]
        try:
            types.update(get_types_from_msg(text, msgtype))
        except TypesysError as err:
            what = f"{index.path}: the bag's definition of {msgtype} does not parse"
            raise DatasetError(f"{what}: {err}") from err
    # The types the bag does not define, and those its definitions use without defining them
    # (std_msgs/Header ...): the standard ones.
    for name, fields in standard.fielddefs.items():
        types.setdefault(name, fields)
    store.register(types)
    for msgtype in sorted(msgtypes & set(index.definitions)):
        md5 = index.definitions[msgtype][1]
        if md5 and store.generate_msgdef(msgtype)[1] != md5:
            raise DatasetError(
                f"{index.path}: the bag's definition of {msgtype} does not give its md5sum {md5}: the "
                "connection record is damaged"
            )
    return store


def _deserialize(reader: Any, bag: Path, conn: Any, data: bytes) -> Any:
    try:
        return reader.deserialize(data, conn.msgtype)
    except (KeyError, ValueError, IndexError, struct.error) as err:
        raise DatasetError(f"{bag}: cannot decode a {conn.msgtype} message on {conn.topic}: {err}") from err


def _pose_sources(
    bag: Path, types: Mapping[str, str], wanted: Collection[str] | None
) -> list[tuple[str, str]]:
    if wanted is None:
        return sorted((t, "") for t, ty in types.items() if ty == POSE_TYPE)
    out = []
    for text in wanted:
        topic, frame = pose_source(text)
        kind = types.get(topic)
        ok = kind == TF_TYPE if frame else kind in POSE_TYPES
        if not ok:
            expected = TF_TYPE if frame else " or ".join(sorted(POSE_TYPES))
            found = sorted(t for t, ty in types.items() if ty in POSE_TYPES or ty == TF_TYPE)
            listed = ", ".join(found[:12]) + (f" and {len(found) - 12} more" if len(found) > 12 else "")
            raise DatasetError(
                f"{bag}: pose source {text} must be {expected}; it is {kind or 'not in the bag'} "
                f"(pose topics in the bag: {listed or 'none'}; a tf frame as /tf:FRAME)"
            )
        out.append((topic, frame))
    return sorted(set(out))


def _range_rows(
    bag: Path, raw: RawMessages, conns: list[Any], ids: Mapping[str, tuple[int, int]]
) -> pd.DataFrame:
    """``topic`` (categorical), ``src, dst, t_ns, stamp_ns, range_m`` of the Range topics (receive order)."""
    groups = raw.groups()
    names = [c.topic for c in conns if c.topic in ids]
    parts: list[tuple[np.ndarray[Any, Any], ...]] = []
    for k, conn in enumerate(conns):
        if conn.topic not in ids or k not in groups:
            continue
        sel = raw.select(groups[k])
        cols = _columns(bag, sel, conn)
        a, b = ids[conn.topic]
        n = len(sel)
        code = np.full(n, names.index(conn.topic), np.int64)
        parts.append(
            (groups[k], code, np.full(n, a), np.full(n, b), sel.t_ns, cols["stamp_ns"], cols["range_m"])
        )
    joined = [np.concatenate([p[i] for p in parts]) if parts else np.zeros(0, np.int64) for i in range(7)]
    order = np.argsort(joined[0], kind="stable")
    return pd.DataFrame(
        {
            "topic": pd.Categorical.from_codes(joined[1][order], categories=names or [""]),
            "src": joined[2][order].astype(np.int64),
            "dst": joined[3][order].astype(np.int64),
            "t_ns": joined[4][order].astype(np.int64),
            "stamp_ns": joined[5][order].astype(np.int64),
            "range_m": joined[6][order].astype(np.float32),
        }
    )


def _pose_rows(bag: Path, raw: RawMessages, conns: list[Any], k: int) -> pd.DataFrame:
    sel = raw.select(raw.conn == k)  # a few pose topics: a mask each is cheap
    cols = _columns(bag, sel, conns[k])
    pos, quat = cols["position"], cols["orientation"]
    frame = pd.DataFrame({"source": conns[k].topic, "t_ns": sel.t_ns, "stamp_ns": cols["stamp_ns"]})
    for i, c in enumerate("xyz"):
        frame[c] = pos[:, i]
    for i, c in enumerate(("qx", "qy", "qz", "qw")):
        frame[c] = quat[:, i]
    return frame


def _columns(bag: Path, sel: RawMessages, conn: Any) -> dict[str, np.ndarray[Any, Any]]:
    try:
        return decode_columns(sel, conn.msgtype)
    except DatasetError as err:
        raise DatasetError(f"{bag}: {conn.topic}: {err}") from None
