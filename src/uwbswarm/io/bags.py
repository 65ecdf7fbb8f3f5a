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

Twins (the two directions of one two-way range) are merged as :mod:`uwbswarm.io.bag_twins` says.

Time. ``t`` is the receive time (s since the Unix epoch) by default, or the header stamp with
``time="header"``. Either way the reader reports, per topic, the median of header stamp minus receive
time, and flags the topics where the two disagree by more than ``STAMP_FLAG_S`` (an unsynchronised clock,
or stamps left at 0).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from uwbswarm.errors import ConfigError, DatasetError
from uwbswarm.io.bag_messages import STAMP_FLAG_S, BagMessages, TopicTime, read_messages
from uwbswarm.io.bag_nlink import nlink_frames
from uwbswarm.io.bag_twins import LinkMerge, TimeSource, merge_twins
from uwbswarm.io.bagcols import ns_to_seconds
from uwbswarm.io.bagfile import (
    DEFAULT_TOPIC_PATTERN,
    BagInfo,
    TopicInfo,
    bag_info,
    is_bag,
    topic_regex,
)
from uwbswarm.io.bagmap import BagMap, Platform
from uwbswarm.io.tables import Anchors, InterRangeTable, RangeTable, TruthTable
from uwbswarm.protocol.ranges import ranges_from_frames
from uwbswarm.protocol.wire import FrameType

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


@dataclass(frozen=True, slots=True)
class BagTables:
    """What :func:`read_bag` makes of a bag.

    Attributes
    ----------
    path : Path
    inter : InterRangeTable
        ``t`` (s), ``node_a``, ``node_b``, ``range_m`` (m): the Range links (one row per measurement, twins
        merged, ``node_a < node_b``) and the inter-node rows of ``nlink_parser`` frames.
    ranges : RangeTable or None
        Anchor-tag ranges of ``nlink_parser`` frames (None when the bag has none).
    truth : TruthTable or None
        ``t, tag_id, x, y, z`` of the truth sources (None when none were asked for).
    anchors : Anchors or None
        Static anchors: the mean positions of constant pose sources and the mapping's fixed positions.
    anchor_tracks : DataFrame or None
        ``t, anchor_id, x, y, z`` (s, m) of moving anchors: pose sources that move, and the platform's
        anchors (its pose composed with their offsets).
    platform : DataFrame or None
        ``t, x, y, z, qx, qy, qz, qw`` of the mapping's platform (body-to-world).
    tag_ids : tuple of int
        The mapping's tag nodes (empty without a mapping).
    time : TimeSource
        Which time ``t`` is.
    n_messages, n_merged, n_single, n_conflict : int
        Range messages read, twin pairs merged, messages without a twin, conflicting twins.
    n_nlink : int
        ``nlink_parser`` messages read.
    times : tuple of TopicTime
        Header stamp (for nlink_parser topics, the module clock) against receive time per topic read.
    """

    path: Path
    inter: InterRangeTable
    ranges: RangeTable | None
    truth: TruthTable | None
    anchors: Anchors | None
    anchor_tracks: pd.DataFrame | None
    platform: pd.DataFrame | None
    tag_ids: tuple[int, ...]
    time: TimeSource
    n_messages: int
    n_merged: int
    n_single: int
    n_conflict: int
    n_nlink: int
    times: tuple[TopicTime, ...]

    @property
    def flagged(self) -> tuple[str, ...]:
        """Topics whose header stamps disagree with the receive time by more than ``STAMP_FLAG_S``."""
        return tuple(t.topic for t in self.times if t.flagged)


def _seconds(t_ns: pd.Series) -> np.ndarray[Any, np.dtype[np.float64]]:
    return ns_to_seconds(t_ns.to_numpy(np.int64))


def read_bag(
    path: str | Path,
    *,
    topic_pattern: str | None = None,
    time: TimeSource | str | None = None,
    truth_topics: Mapping[str, int] | None = None,
    anchor_topics: Mapping[str, int] | None = None,
    mapping: BagMap | None = None,
    anchor_spread_m: float = 0.05,
    poses_only: bool = False,
    need_ranges: bool = True,
) -> BagTables:
    """Read a bag's UWB ranges, truth and anchors as the tidy tables.

    Parameters
    ----------
    path : str or Path
        A ROS 1 ``.bag`` file, a ROS 2 bag folder or its ``metadata.yaml``.
    topic_pattern : str, optional
        Range topics, ``{a}`` and ``{b}`` standing for the node ids (default the mapping's, else
        :data:`DEFAULT_TOPIC_PATTERN`).
    time : {"receive", "header"}, optional
        Which time becomes ``t`` (s); default the mapping's, else the receive time.
    truth_topics : mapping of str to int, optional
        Pose source -> tag id of its truth rows (added to the mapping's).
    anchor_topics : mapping of str to int, optional
        Pose source -> anchor id (added to the mapping's): static where the pose stays within
        ``anchor_spread_m``, else a moving anchor.
    mapping : BagMap, optional
        Node roles, pose sources and the platform (:mod:`uwbswarm.io.bagmap`).
    anchor_spread_m : float, m
        Largest spread (max - min, any axis) of a static anchor's pose source.
    poses_only : bool
        Read the pose sources alone (the truth of an evaluation): the bag need hold no UWB topic, and the
        range tables come back empty.
    need_ranges : bool
        Whether a bag without UWB topics is an error; else (``bag convert`` of a mocap-only bag) its pose
        sources are read and the range tables are empty.

    Raises
    ------
    DatasetError
        See :func:`read_messages`; also a pose source without messages, two nlink_parser topics that
        publish the same tag id, and a platform whose orientation is not a rotation.
    """
    bag_map = mapping or BagMap()
    source = TimeSource.parse(time or bag_map.time or TimeSource.RECEIVE)
    truth_map = {s: tag for tag, s in bag_map.tags.items() if s} | dict(truth_topics or {})
    anchor_map = {s: a for a, s in bag_map.anchors.items() if isinstance(s, str)} | dict(anchor_topics or {})
    platform = bag_map.platform
    wanted = [*truth_map, *anchor_map, *([platform.pose] if platform else [])]
    msgs = read_messages(
        path,
        topic_pattern=topic_pattern or bag_map.topic_pattern,
        pose_topics=wanted,
        poses_only=poses_only,
        need_ranges=need_ranges or not wanted,
    )
    merge = merge_twins(msgs.ranges, time=source)
    nl_anchor, nl_inter, nl_times = _nlink_tables(msgs, source, bag_map.nlink)
    inter_frame = pd.DataFrame(
        {
            "t": _seconds(merge.table["t_ns"]),
            "node_a": merge.table["node_a"],
            "node_b": merge.table["node_b"],
            "range_m": merge.table["range_m"].astype(np.float64),
        }
    )
    if len(nl_inter):
        inter_frame = pd.concat([inter_frame, nl_inter], ignore_index=True).sort_values("t", kind="stable")
    inter = InterRangeTable.from_frame(inter_frame, source=str(msgs.path))
    ranges = RangeTable.from_frame(nl_anchor, source=str(msgs.path)) if len(nl_anchor) else None
    if len(merge.table) and not len(msgs.nlink.messages):
        _check_roles(msgs.path, bag_map, merge.table)
    key = "stamp_ns" if source is TimeSource.HEADER else "t_ns"
    poses = msgs.poses
    for s in wanted:
        if not (poses["source"] == s).any():
            raise DatasetError(f"{msgs.path}: pose source {s} has no messages")
    truth = None
    if truth_map:
        sel = poses[poses["source"].isin(list(truth_map))]
        sel = sel.assign(tag_id=sel["source"].map(truth_map).astype(np.int64), t_key=sel[key])
        sel = sel.sort_values(["t_key", "tag_id"], kind="stable", ignore_index=True)
        frame = pd.DataFrame({"t": _seconds(sel["t_key"]), "tag_id": sel["tag_id"]})
        truth = TruthTable.from_frame(frame.assign(x=sel["x"], y=sel["y"], z=sel["z"]), source=str(msgs.path))
    static: list[tuple[int, float, float, float]] = [
        (a, *xyz) for a, xyz in bag_map.anchors.items() if not isinstance(xyz, str)
    ]
    tracks: list[pd.DataFrame] = []
    for topic, anchor_id in sorted(anchor_map.items(), key=lambda kv: kv[1]):
        sel = poses[poses["source"] == topic]
        xyz = sel[["x", "y", "z"]].to_numpy(np.float64)
        spread = float(np.ptp(xyz, axis=0).max())
        if spread <= anchor_spread_m:
            # A constant topic keeps its exact value (a float mean of equal values can be an ulp off).
            static.append((anchor_id, *(xyz[0] if spread == 0 else xyz.mean(axis=0))))
        else:
            tracks.append(
                pd.DataFrame({"t": _seconds(sel[key]), "anchor_id": np.int64(anchor_id)}).assign(
                    x=xyz[:, 0], y=xyz[:, 1], z=xyz[:, 2]
                )
            )
    plat = None
    if platform is not None:
        plat, carried = _platform(msgs.path, poses[poses["source"] == platform.pose], platform, key)
        tracks.append(carried)
    anchors = None
    if static:
        rows = sorted(static)
        anchors = Anchors.from_frame(pd.DataFrame(rows, columns=["anchor_id", "x", "y", "z"]), str(msgs.path))
    anchor_tracks = None
    if tracks:
        anchor_tracks = pd.concat(tracks, ignore_index=True).sort_values(["t", "anchor_id"], kind="stable")
        anchor_tracks = anchor_tracks.reset_index(drop=True)
    times = tuple(sorted((*msgs.time_report(), *nl_times), key=lambda t: t.topic))
    for t in times:
        if t.flagged:
            log.info(
                "%s: %s header stamps are %+.3f s off the receive time", msgs.path, t.topic, t.median_offset_s
            )
    return BagTables(
        path=msgs.path,
        inter=inter,
        ranges=ranges,
        truth=truth,
        anchors=anchors,
        anchor_tracks=anchor_tracks,
        platform=plat,
        tag_ids=tuple(sorted(bag_map.tags)),
        time=source,
        n_messages=merge.n_messages,
        n_merged=merge.n_merged,
        n_single=merge.n_single,
        n_conflict=merge.n_conflict,
        n_nlink=len(msgs.nlink.messages),
        times=times,
    )


def _check_roles(bag: Path, bag_map: BagMap, links: pd.DataFrame) -> None:
    """With Range topics a node id is one radio: a mapping may not give it two roles, and a mapped node no
    range topic names is said (a typo shows up only later, as a tag without truth)."""
    anchors = bag_map.anchor_ids
    both = sorted(anchors & set(bag_map.tags))
    if both:
        raise ConfigError(
            f"{bag_map.source}: node {both[0]} is in [anchors] and in [tags]; the Range topics of {bag} name "
            "each radio by one id: give it one role"
        )
    ranged = set(links["node_a"].tolist()) | set(links["node_b"].tolist())
    missing = sorted((anchors | set(bag_map.tags)) - ranged)
    if missing:
        log.warning(
            "%s: nodes %s of the mapping are in no range topic of %s (nodes ranged: %s)",
            bag_map.source,
            missing,
            bag,
            sorted(ranged),
        )


def _nlink_tables(
    msgs: BagMessages, source: TimeSource, tag_of_topic: Mapping[str, int]
) -> tuple[pd.DataFrame, pd.DataFrame, tuple[TopicTime, ...]]:
    """Anchor and inter-node rows of the nlink_parser messages, and their module clock against receipt."""
    nl = msgs.nlink
    if not nl.messages:
        return pd.DataFrame(), pd.DataFrame(), ()
    arrival = _seconds(pd.Series(nl.t_ns))
    frames = nlink_frames(nl.messages, arrival, module_clock=source is TimeSource.HEADER)
    topics = np.asarray(nl.topics, dtype=object)
    own = np.array([int(m.id) for _, m in nl.messages], dtype=np.int64)
    kind = frames.frame_type
    # Namespaced copies (/uav1/..., /uav2/...) are several tags: a tag id is one topic's.
    mine = kind != FrameType.ANCHOR_FRAME0
    for topic, tag in tag_of_topic.items():
        own[mine & (topics == topic)] = tag
    seen: dict[int, str] = {}
    for topic, tag in sorted({(str(t), int(i)) for t, i in zip(topics[mine], own[mine], strict=True)}):
        if tag in seen:
            raise DatasetError(
                f"{msgs.path}: topics {seen[tag]} and {topic} both publish tag id {tag}; give each its "
                "tag id in the mapping's [nlink] table"
            )
        seen[tag] = topic
    ranges = ranges_from_frames(frames, "vendor")
    a, i = ranges.anchor, ranges.inter
    own_a = np.where(np.isin(a.frame_type, [FrameType.ANCHOR_FRAME0]), a.tag_id, own[a.frame_index])
    anchor = pd.DataFrame({"t": a.t, "tag_id": own_a, "anchor_id": a.anchor_id, "range_m": a.range_m})
    inter = pd.DataFrame({"t": i.t, "node_a": own[i.frame_index], "node_b": i.node_b, "range_m": i.range_m})
    if ranges.rssi:
        anchor = anchor.assign(fp_rssi_db=a.fp_rssi_db, rx_rssi_db=a.rx_rssi_db)
    times = []
    for topic in sorted(set(nl.topics)):
        k = topics == topic
        clock = np.array(
            [int(m.local_time) for (_, m), on in zip(nl.messages, k, strict=True) if on], np.int64
        )
        median = float(np.median(clock * 1e-3 - arrival[k]))
        times.append(
            TopicTime(topic, int(k.sum()), median, bool((clock == 0).all()), abs(median) > STAMP_FLAG_S)
        )
    return anchor, inter, tuple(times)


def _platform(
    bag: Path, poses: pd.DataFrame, platform: Platform, key: str
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The platform's pose table and its anchors' world tracks, ``p = t + R b`` per pose."""
    from scipy.spatial.transform import Rotation

    quat = poses[["qx", "qy", "qz", "qw"]].to_numpy(np.float64)
    norm = np.linalg.norm(quat, axis=1)
    if not (np.isfinite(norm).all() and (np.abs(norm - 1.0) < 1e-3).all()):
        bad = int(np.flatnonzero(~(np.abs(norm - 1.0) < 1e-3))[0])
        raise DatasetError(
            f"{bag}: platform pose {platform.pose} message {bad} has orientation {quat[bad].tolist()}, "
            "not a unit quaternion"
        )
    t = _seconds(poses[key])
    pos = poses[["x", "y", "z"]].to_numpy(np.float64)
    rot = Rotation.from_quat(quat / norm[:, None])
    table = pd.DataFrame({"t": t, "x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2]})
    table = table.assign(qx=quat[:, 0], qy=quat[:, 1], qz=quat[:, 2], qw=quat[:, 3])
    parts = []
    for anchor_id, offset in sorted(platform.offsets.items()):
        world = pos + rot.apply(np.asarray(offset, np.float64))
        parts.append(
            pd.DataFrame({"t": t, "anchor_id": np.int64(anchor_id)}).assign(
                x=world[:, 0], y=world[:, 1], z=world[:, 2]
            )
        )
    return table.reset_index(drop=True), pd.concat(parts, ignore_index=True)
