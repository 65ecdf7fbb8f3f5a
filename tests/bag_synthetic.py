"""A small synthetic bag, written as ROS 1 and as ROS 2 with rosbags' writers, and the tables it must give.

Link 1-5 is published on both ``/uwb/tof/n_1/n_5/distance`` and ``/uwb/tof/n_5/n_1/distance``:

====  ============================  ========================================  =======
k     n_1/n_5 (receive, stamp)      n_5/n_1 (receive, stamp)                  range_m
====  ============================  ========================================  =======
0     T0, T0 - 10 s                 T0 + 5 ms, T0 - 10 s + 0.3 ms             1.0
1     T0 + 100 ms, same - 10 s      T0 + 105 ms, + 0.3 ms                     1.25
2     T0 + 200 ms, same - 10 s      T0 + 196 ms (first receipt), + 0.3 ms     1.5
3     -                             T0 + 300 ms, T0 + 290 ms (no twin)        2.0
====  ============================  ========================================  =======

So 7 messages -> 4 measurements, 3 twins merged, 1 without a twin; the range stamps run 10 s behind the
receive clock (flagged). ``/mocap/uav5`` (PoseStamped, truth of tag 5) has 3 poses (k, 2k, 1) m at
T0 + 50 ms + k * 100 ms stamped 10 s behind too; ``/anchor_1`` is a constant (0.5, 0.25, 0.0) m with stamp 0.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

T0_NS = 1_700_000_000 * 1_000_000_000
MS = 1_000_000
HEADER_LAG_NS = 10_000 * MS
FWD = "/uwb/tof/n_1/n_5/distance"
REV = "/uwb/tof/n_5/n_1/distance"
POSE = "/mocap/uav5"
ANCHOR = "/anchor_1"

#: (topic, receive ns, stamp ns, range m)
RANGES: list[tuple[str, int, int, float]] = [
    (FWD, T0_NS, T0_NS - HEADER_LAG_NS, 1.0),
    (REV, T0_NS + 5 * MS, T0_NS - HEADER_LAG_NS + MS * 3 // 10, 1.0),
    (FWD, T0_NS + 100 * MS, T0_NS + 100 * MS - HEADER_LAG_NS, 1.25),
    (REV, T0_NS + 105 * MS, T0_NS + 100 * MS - HEADER_LAG_NS + MS * 3 // 10, 1.25),
    (REV, T0_NS + 196 * MS, T0_NS + 200 * MS - HEADER_LAG_NS + MS * 3 // 10, 1.5),
    (FWD, T0_NS + 200 * MS, T0_NS + 200 * MS - HEADER_LAG_NS, 1.5),
    (REV, T0_NS + 300 * MS, T0_NS + 290 * MS - HEADER_LAG_NS, 2.0),
]
#: Expected inter-node rows: (receive ns, header ns, node_a, node_b, range m), one per measurement.
MEASUREMENTS = [
    (T0_NS, T0_NS - HEADER_LAG_NS, 1, 5, 1.0),
    (T0_NS + 100 * MS, T0_NS + 100 * MS - HEADER_LAG_NS, 1, 5, 1.25),
    (T0_NS + 196 * MS, T0_NS + 200 * MS - HEADER_LAG_NS + MS * 3 // 10, 1, 5, 1.5),
    (T0_NS + 300 * MS, T0_NS + 290 * MS - HEADER_LAG_NS, 1, 5, 2.0),
]
#: (receive ns, stamp ns, x, y, z)
POSES = [
    (T0_NS + 50 * MS + k * 100 * MS, T0_NS + 50 * MS + k * 100 * MS - HEADER_LAG_NS, k, 2 * k, 1.0)
    for k in range(3)
]
ANCHOR_POSES = [(T0_NS + k * 100 * MS, 0, 0.5, 0.25, 0.0) for k in range(2)]


def _messages(store: Any) -> list[tuple[str, str, int, Any]]:
    """(topic, msgtype, receive ns, message) in receive order."""
    types = store.types
    header = types["std_msgs/msg/Header"]
    stamp = types["builtin_interfaces/msg/Time"]
    rng = types["sensor_msgs/msg/Range"]
    pose_stamped = types["geometry_msgs/msg/PoseStamped"]
    pose, point, quat = (types[f"geometry_msgs/msg/{n}"] for n in ("Pose", "Point", "Quaternion"))

    extra = {"seq": 0} if "seq" in header.__dataclass_fields__ else {}  # ROS 1 headers count messages

    def hdr(ns: int) -> Any:
        t = stamp(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        return header(stamp=t, frame_id="uwb", **extra)

    out = []
    for topic, t, s, r in RANGES:
        msg = rng(header=hdr(s), radiation_type=0, field_of_view=0.0, min_range=0.0, max_range=0.0, range=r)
        out.append((topic, "sensor_msgs/msg/Range", t, msg))
    for topic, rows in ((POSE, POSES), (ANCHOR, ANCHOR_POSES)):
        for t, s, x, y, z in rows:
            p = pose(
                position=point(x=float(x), y=float(y), z=float(z)),
                orientation=quat(x=0.0, y=0.0, z=0.0, w=1.0),
            )
            out.append((topic, "geometry_msgs/msg/PoseStamped", t, pose_stamped(header=hdr(s), pose=p)))
    return sorted(out, key=lambda m: m[2])


def write_ros1(path: Path) -> Path:
    """Write the synthetic bag as a ROS 1 ``.bag`` file."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    with Writer(path) as writer:
        conns: dict[str, Any] = {}
        for topic, msgtype, t, msg in _messages(store):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(conns[topic], t, store.serialize_ros1(msg, msgtype))
    return path


def write_ros2(path: Path, storage: str = "sqlite3") -> Path:
    """Write the synthetic bag as a ROS 2 bag folder (``"sqlite3"`` or ``"mcap"`` storage)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_FOXY)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=8, storage_plugin=plugin) as writer:
        conns: dict[str, Any] = {}
        for topic, msgtype, t, msg in _messages(store):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(conns[topic], t, store.serialize_cdr(msg, msgtype))
    return path


def write_bag(
    path: Path, build: Any, kind: str, *, compression: str = "none", chunk_bytes: int | None = None
) -> Path:
    """Write the messages ``build(store)`` gives, (topic, msgtype, receive ns, message) in receive order, as
    a ROS 1 bag (``kind="ros1"``) or a ROS 2 bag folder (``"ros2"`` SQLite, ``"mcap"``), with nlink_parser's
    types registered. ROS 1: chunks compressed with ``compression`` (``bz2``, ``lz4``), of about
    ``chunk_bytes`` each (rosbags' default: one large chunk)."""
    from rosbags.typesys import Stores, get_typestore

    from uwbswarm.io.bag_nlink import register_nlink

    store = get_typestore(Stores.ROS1_NOETIC if kind == "ros1" else Stores.ROS2_FOXY)
    register_nlink(store)
    if kind == "ros1":
        from rosbags.rosbag1 import Writer as Writer1

        writer: Any = Writer1(path)
        if compression != "none":
            writer.set_compression(getattr(Writer1.CompressionFormat, compression.upper()))
        if chunk_bytes is not None:
            writer.chunk_threshold = chunk_bytes
        serialize: Any = store.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=8, storage_plugin=plugin)
        serialize = store.serialize_cdr
    with writer:
        conns: dict[str, Any] = {}
        for topic, msgtype, t, msg in build(store):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(conns[topic], t, serialize(msg, msgtype))
    return path


def copy_mcap(
    src: Path, dst: Path, *, compression: str = "", chunk_messages: int | None = None, swap: bool = False
) -> Path:
    """Copy the ROS 2 bag folder ``src`` message for message into an MCAP bag folder ``dst`` with rosbags'
    writer. Chunks are compressed with ``compression`` (``""``, ``"lz4"``, ``"zstd"``) and closed every
    ``chunk_messages`` messages (else at rosbags' 1 MiB); ``swap`` writes each pair of messages in reverse,
    so the log times run backwards inside chunks and across their ends."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from uwbswarm.io.bag_nlink import register_nlink

    store = get_typestore(Stores.ROS2_FOXY)
    register_nlink(store)
    writer = Writer(dst, version=8, storage_plugin=StoragePlugin.MCAP)
    if compression == "zstd":
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with Reader(src) as reader, writer:
        if compression == "lz4":
            import lz4.frame

            # rosbags writes zstd chunks only; its MCAP writer names and applies its chunk codec here.
            storage: Any = writer.storage
            storage.compression, storage.compressor = "lz4", lz4.frame.compress
        conns = {}
        for c in reader.connections:
            if c.msgtype not in store.fielddefs:  # rosgraph_msgs/Log: copied, never decoded
                store.register(get_types_from_msg("", c.msgtype))
            conns[c.id] = writer.add_connection(
                c.topic,
                c.msgtype,
                typestore=store,
                offered_qos_profiles=c.ext.offered_qos_profiles,  # type: ignore[attr-defined]
            )
        messages = list(reader.messages())
        if swap:
            messages[0::2], messages[1::2] = messages[1::2], messages[0::2][: len(messages[1::2])]
        for k, (c, t, data) in enumerate(messages):
            writer.write(conns[c.id], t, data)
            if chunk_messages and (k + 1) % chunk_messages == 0:
                writer.storage.close_chunk()  # type: ignore[union-attr]
    return dst


def unindexed(data: bytes) -> bytes:
    """The bag as a recorder killed before it closed leaves it: its header's index_pos (where the index
    lies) still 0, and no index."""
    out = bytearray(data)
    at = out.index(b"index_pos=") + len(b"index_pos=")
    (index_pos,) = struct.unpack("<Q", out[at : at + 8])
    out[at : at + 8] = bytes(8)
    return bytes(out[:index_pos])
