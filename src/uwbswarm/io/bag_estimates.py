"""Estimates read back from a bag that uwbswarm wrote (:mod:`uwbswarm.io.bag_writer`): the round trip.

Each ``/uwbswarm/<name>/pose`` topic (``PoseWithCovarianceStamped``) is one trajectory; ``<name>`` is the
writer's ``tag5``, ``ch3/tag5`` or ``run2/ch3/tag5``, so the run, channel and tag come back as columns. The
statuses come from the ``/status`` twin of each pose topic where the bag has one (bags written before it
existed have none, and their table has no status column). The estimate table is rebuilt with ``t`` from the
header stamps, ``x y z``, the ``sigma_*`` and ``cov_*`` of the position block, the orientation where a pose
carries one (the writer gives plain fixes the identity: a table whose every orientation is the identity
reads back without them), and ``status``. Columns the messages do not hold (velocities, range counts) are
not in it.

The messages are read from the container's own index (:func:`uwbswarm.io.bag_messages.bag_index`, so a
copy of the bag cut short reads as far as it goes) and deserialised one by one: an estimate bag holds one
message per fix, a few thousand at the rates uwbswarm writes.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from uwbswarm.errors import DatasetError
from uwbswarm.io.bag_messages import bag_index, deserialized
from uwbswarm.io.bag_nlink import NLINK_RANGE_TYPES
from uwbswarm.io.bag_writer import STRING_TYPE
from uwbswarm.io.bagcols import NS_PER_S, ns_to_seconds
from uwbswarm.io.bagfile import POSE_TYPES, RANGE_TYPE, TF_TYPE, bag_path, open_bag

__all__ = ["estimate_truth_topics", "read_estimates_bag"]

POSE_COV_TYPE = "geometry_msgs/msg/PoseWithCovarianceStamped"
_TOPIC = re.compile(r"^/uwbswarm/(?:run(?P<run>[^/]+)/)?(?:ch(?P<channel>-?\d+)/)?tag(?P<tag_id>-?\d+)/pose$")


def _key(text: str | None) -> Any:
    """A run or channel of a topic name: an int where it reads back as the same text (the writer's
    ``run2``), else the text (``007`` stays ``"007"``)."""
    if text is None:
        return None
    return int(text) if re.fullmatch(r"-?\d+", text) and str(int(text)) == text else text


def _messages(bag: Path) -> tuple[dict[str, str], Callable[[list[str]], list[tuple[str, Any]]]]:
    """The bag's topic types, and a reader of (topic, message) of some topics in receive order: from the
    container's own index where it reads (a recovered ROS 1 bag too), else through rosbags."""
    index = bag_index(bag)
    if index is not None:
        chosen = index

        def from_index(topics: list[str]) -> list[tuple[str, Any]]:
            got = deserialized(chosen, sorted(topics))
            if got is None:
                raise DatasetError(f"{bag}: its messages do not have their record layout")
            return [(topic, msg) for topic, _, _, msg in got]

        return dict(index.topics), from_index

    with open_bag(bag) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}

    def from_rosbags(topics: list[str]) -> list[tuple[str, Any]]:
        out = []
        with open_bag(bag) as reader:
            conns = [c for c in reader.connections if c.topic in topics]
            for conn, _, data in reader.messages(connections=conns) if conns else ():
                try:
                    out.append((conn.topic, reader.deserialize(data, conn.msgtype)))
                except (KeyError, ValueError, IndexError) as err:
                    raise DatasetError(
                        f"{bag}: cannot decode a {conn.msgtype} message on {conn.topic}: {err}"
                    ) from err
        return out

    return types, from_rosbags


def estimate_truth_topics(path: str | Path) -> dict[str, int]:
    """The pose topics of a bag of estimates alone (what ``solve -o fixes.bag`` writes), by the tag id their
    names carry (``/uwbswarm/tag5/pose`` -> 5): the truth ``bag convert`` reads from such a bag when no pose
    source is named. Empty when the bag holds a UWB topic (Range or nlink_parser: the ranges are what it
    is for), a tag has several trajectories (run or channel levels: which is the truth is the user's), or
    the bag holds another pose source (mocap, tf: that would be the truth meant)."""
    types, _ = _messages(bag_path(path))
    if any(ty == RANGE_TYPE or ty in NLINK_RANGE_TYPES for ty in types.values()):
        return {}
    found = {t: m for t, ty in types.items() if ty == POSE_COV_TYPE and (m := _TOPIC.match(t)) is not None}
    if any(m["run"] is not None or m["channel"] is not None for m in found.values()):
        return {}
    # Another pose source (a mocap topic, tf) is the truth a user would mean: never the estimates instead.
    if any(t not in found and (ty in POSE_TYPES or ty == TF_TYPE) for t, ty in types.items()):
        return {}
    return {t: int(m["tag_id"]) for t, m in sorted(found.items())}


def read_estimates_bag(path: str | Path) -> pd.DataFrame:
    """The estimate table of a bag written by ``solve -o out.bag``, one row per pose message.

    Raises
    ------
    DatasetError
        When the bag cannot be read, or holds no ``/uwbswarm/.../pose`` topic of PoseWithCovarianceStamped
        (the message lists the pose topics it has: a recording's truth is read with ``--truth BAG:/topic``).
    """
    bag = bag_path(path)
    types, messages = _messages(bag)
    if not types:
        raise DatasetError(f"{bag}: an empty bag (no topic)")
    found = {t: _TOPIC.match(t) for t, ty in types.items() if ty == POSE_COV_TYPE}
    names = {topic: m for topic, m in found.items() if m is not None}
    if not names:
        others = sorted(t for t, ty in types.items() if "Pose" in ty or "Odom" in ty)
        raise DatasetError(
            f"{bag}: no uwbswarm estimate topic (/uwbswarm/tag<id>/pose, {POSE_COV_TYPE}); pose topics "
            f"in the bag: {', '.join(others[:12]) or 'none'} (a recording's poses are truth: --truth "
            "BAG:/topic)"
        )
    status_of = {topic[: -len("pose")] + "status": topic for topic in names}
    has_status = {status_of[t] for t, ty in types.items() if t in status_of and ty == STRING_TYPE}
    rows: dict[str, list[tuple[int, Any]]] = {topic: [] for topic in names}
    statuses: dict[str, list[str]] = {topic: [] for topic in has_status}
    for topic, msg in messages([*names, *(t for t in status_of if status_of[t] in has_status)]):
        if topic in names:
            rows[topic].append((msg.header.stamp.sec * NS_PER_S + msg.header.stamp.nanosec, msg.pose))
        else:
            statuses[status_of[topic]].append(str(msg.data))
    parts = [
        _trajectory(bag, topic, names[topic], rows[topic], statuses.get(topic)) for topic in sorted(names)
    ]
    frame = pd.concat(parts, ignore_index=True)
    if frame["orientation"].any():
        frame = frame.drop(columns="orientation")
    else:
        frame = frame.drop(columns=["orientation", "qx", "qy", "qz", "qw"])
    keys = [c for c in ("run", "channel") if frame[c].notna().any()]
    frame = frame.drop(columns=[c for c in ("run", "channel") if c not in keys])
    if "status" in frame.columns and frame["status"].isna().all():
        frame = frame.drop(columns="status")
    # The columns in the order of the estimate table (Estimates.to_frame, with solve's run first).
    order = [*(["run"] if "run" in keys else []), "t", "tag_id", *(["channel"] if "channel" in keys else [])]
    frame = frame[[*order, *(c for c in frame.columns if c not in order)]]
    return frame.sort_values(["t", *keys, "tag_id"], kind="stable", ignore_index=True)


def _trajectory(
    bag: Path,
    topic: str,
    name: re.Match[str],
    rows: list[tuple[int, Any]],
    statuses: list[str] | None,
) -> pd.DataFrame:
    """One pose topic's rows; ``orientation`` says per row whether the pose is not the identity. The writer
    puts one status per pose, in the poses' order (matched by position, not time: a bag recorded again has
    new receive times)."""
    ns = np.array([t for t, _ in rows], np.int64)
    pos = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for _, p in rows], float)
    quat = np.array(
        [
            [p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z, p.pose.orientation.w]
            for _, p in rows
        ],
        float,
    )
    cov = np.array([np.asarray(p.covariance, float).reshape(6, 6) for _, p in rows]).reshape(-1, 6, 6)
    frame = pd.DataFrame(
        {
            # Whole seconds and the rest apart: the float written (bag_writer.seconds_to_ns).
            "t": ns_to_seconds(ns),
            "run": _key(name["run"]),
            "channel": _key(name["channel"]),
            "tag_id": int(name["tag_id"]),
        }
    )
    for i, axis in enumerate("xyz"):
        frame[axis] = pos.reshape(-1, 3)[:, i]
    for i, axis in enumerate("xyz"):
        frame[f"sigma_{axis}"] = np.sqrt(np.clip(cov[:, i, i], 0.0, None))
    for (i, j), col in (((0, 1), "cov_xy"), ((0, 2), "cov_xz"), ((1, 2), "cov_yz")):
        frame[col] = cov[:, i, j]
    frame["orientation"] = (quat.reshape(-1, 4) != [0.0, 0.0, 0.0, 1.0]).any(axis=1)
    for i, axis in enumerate(("qx", "qy", "qz", "qw")):
        frame[axis] = quat.reshape(-1, 4)[:, i]
    if statuses is not None and len(statuses) != len(rows):
        raise DatasetError(
            f"{bag}: {topic[: -len('pose')]}status holds {len(statuses)} statuses for {len(rows)} poses (one "
            "each in a bag uwbswarm wrote)"
        )
    frame["status"] = None if statuses is None else [s or None for s in statuses]  # "": none given
    return frame
