"""Bag messages in columns: the raw payloads of chosen topics, and the fixed-layout types decoded at once.

Why by hand: ``rosbags`` yields one message per Python call and deserialises it into objects (about 1e4-3e4
messages/s here), which makes a ten-minute UWB recording take longer to read than to solve. The types uwbswarm
reads in bulk (``sensor_msgs/Range``, ``geometry_msgs/PoseStamped``, ``PoseWithCovarianceStamped``,
``nav_msgs/Odometry``) have a fixed layout apart from their header's ``frame_id`` string (and Odometry's
``child_frame_id``), so every field of every message is one numpy gather over the concatenated payloads. The
container's index is read here too (:class:`Ros1Index`, :class:`Sqlite2Index`, MCAP in :mod:`.bagmcap`:
``rosbags`` takes longer to open a bag than this takes to read it). Anything else (per-message compression,
an MCAP file without summary or message indexes, a layout that does not consume its message exactly) goes
through ``rosbags`` message by message into the same :class:`RawMessages`, so the decoders below are the only
ones. The tests check every column against ``rosbags``' own deserialisation on the real fixtures, in every
container.

Serialisations: ROS 1 is packed little-endian with a ``uint32 seq`` first in every header and strings as
``uint32 length`` + bytes; ROS 2 CDR has a 4-byte encapsulation header (little-endian only here), aligns each
primitive to its size counted from the end of that header, and counts a string's terminating NUL in its
length.
"""

from __future__ import annotations

import struct
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from typing import TYPE_CHECKING, Any, BinaryIO

import numpy as np
import numpy.typing as npt

from uwbswarm.errors import DatasetError

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import Connection

__all__ = [
    "COLUMN_TYPES",
    "NS_PER_S",
    "RawMessages",
    "Ros1Index",
    "Sqlite2Index",
    "decode_columns",
    "ns_to_seconds",
    "raw_messages",
]

I64 = npt.NDArray[np.int64]
U8 = npt.NDArray[np.uint8]

RANGE = "sensor_msgs/msg/Range"
POSE = "geometry_msgs/msg/PoseStamped"
POSE_COV = "geometry_msgs/msg/PoseWithCovarianceStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
#: The message types :func:`decode_columns` reads.
COLUMN_TYPES = frozenset({RANGE, POSE, POSE_COV, ODOMETRY})
#: The first line of every ROS 1 bag (format 2.0).
ROS1_MAGIC = b"#ROSBAG V2.0\n"
#: Nanoseconds per second (bag times are integer nanoseconds).
NS_PER_S = 1_000_000_000


def ns_to_seconds(t_ns: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Integer ns as float s, whole seconds and the rest apart: the float nearest the exact decimal time."""
    t = np.asarray(t_ns, dtype=np.int64)
    out: npt.NDArray[np.float64] = (t // NS_PER_S).astype(np.float64) + (t % NS_PER_S) * 1e-9
    return out


@dataclass(frozen=True, slots=True, eq=False)
class RawMessages:
    """The payloads of n messages in receive order (ties in container order), concatenated.

    Attributes
    ----------
    t_ns : (n,) int64, ns
        Receive times.
    conn : (n,) int64
        Index of each message's connection in the list asked for.
    buf : (total,) uint8
        The payloads one after the other.
    start, size : (n,) int64
        Where each payload starts in ``buf`` and its length in bytes.
    cdr : bool
        ROS 2 CDR payloads (else ROS 1).
    fast : bool
        Read in bulk from the container (else message by message through ``rosbags``).
    """

    t_ns: I64
    conn: I64
    buf: U8
    start: I64
    size: I64
    cdr: bool
    fast: bool

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    def select(self, keep: npt.NDArray[np.bool_] | I64) -> RawMessages:
        """The messages where ``keep`` holds, or at the indices ``keep`` (the buffer is shared)."""
        return RawMessages(
            self.t_ns[keep], self.conn[keep], self.buf, self.start[keep], self.size[keep], self.cdr, self.fast
        )

    def groups(self) -> dict[int, I64]:
        """Connection index -> the indices of its messages, in order."""
        if not len(self.conn):
            return {}
        order = np.argsort(self.conn, kind="stable")
        keys, first = np.unique(self.conn[order], return_index=True)
        return {int(k): part for k, part in zip(keys, np.split(order, first[1:]), strict=True)}


def _cat(parts: list[I64]) -> I64:
    return np.concatenate(parts) if parts else np.zeros(0, np.int64)


def _assemble(
    t: list[I64],
    conn: list[I64],
    chunks: list[bytes],
    starts: list[I64],
    sizes: list[I64],
    cdr: bool,
    fast: bool,
) -> RawMessages:
    """Join per-part columns: part k's starts are offsets into chunks[k]."""
    base = np.cumsum([0, *(len(c) for c in chunks)])[:-1].astype(np.int64)
    t_ns, c, size = _cat(t), _cat(conn), _cat(sizes)
    start = _cat([s + b for s, b in zip(starts, base, strict=True)])
    buf = np.frombuffer(b"".join(chunks), dtype=np.uint8)
    order = np.argsort(t_ns, kind="stable")
    return RawMessages(t_ns[order], c[order], buf, start[order], size[order], cdr, fast)


def raw_messages(reader: AnyReader, conns: list[Connection]) -> RawMessages:
    """The payloads of the messages on ``conns`` (connections of the open ``reader``), message by message.

    The way for containers without an index of their own here (compressed ROS 2 bags, MCAP files that
    :class:`McapIndex` does not read).
    """
    if not conns:
        z = np.zeros(0, np.int64)
        return RawMessages(z, z, np.zeros(0, np.uint8), z, z, bool(reader.is2), False)
    t, conn, chunks, starts, sizes = [], [], [], [], []
    index = {id(c): k for k, c in enumerate(conns)}
    offset = 0
    for c, t_ns, data in reader.messages(connections=conns):  # conns is not empty: none would mean all
        t.append(t_ns)
        conn.append(index[id(c)])
        chunks.append(bytes(data))
        starts.append(offset)
        sizes.append(len(data))
        offset += len(data)
    cols = [[np.asarray(v, dtype=np.int64)] for v in (t, conn, starts, sizes)]
    return _assemble(cols[0], cols[1], [b"".join(chunks)], cols[2], cols[3], reader.is2, False)


def _u32(raw: U8, at: I64) -> I64:
    return _uint(raw, at, "<u4")


def _uint(raw: U8, at: I64, dtype: str) -> I64:
    """The little-endian unsigned integers of ``dtype`` at byte offsets ``at`` (n,), as int64."""
    width = np.dtype(dtype).itemsize
    idx = at[:, None] + np.arange(width)
    return np.ascontiguousarray(raw[idx]).view(dtype)[:, 0].astype(np.int64)


def _has_op(raw: U8, off: I64, length: int, op: int) -> bool:
    """Every record header at ``off`` (``length`` bytes) holds ``op=<op>`` where the first one has it."""
    first = bytes(raw[off[0] + 4 : off[0] + 4 + length])
    at = first.find(b"op=")
    if at < 0:
        return False
    return bool((raw[off + 4 + at + 3] == op).all()) and bool(
        (raw[off[:, None] + 4 + at + np.arange(3)] == np.frombuffer(b"op=", np.uint8)).all()
    )


def _ros2_info(folder: Path, storage: str) -> tuple[list[Path], list[tuple[str, str, str]]] | None:
    """A ROS 2 bag folder's storage files and its metadata's topics (name, type, serialization format), or
    None when its ``metadata.yaml`` does not parse, names another storage or compresses."""
    import yaml  # type: ignore[import-untyped]

    # libyaml's loader when PyYAML was built with it (about 50x the pure-Python one).
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    try:
        meta = yaml.load((folder / "metadata.yaml").read_text(), Loader=loader)
        info = meta["rosbag2_bagfile_information"]
        if info.get("storage_identifier") != storage or info.get("compression_mode") not in ("", None):
            return None
        # As rosbags: the files lie beside metadata.yaml (rosbag2 before version 4 prefixed the folder).
        files = [folder / PurePath(str(name)).name for name in info["relative_file_paths"]]
        topics = [
            (str(t["name"]), str(t["type"]), str(t.get("serialization_format")))
            for t in (e["topic_metadata"] for e in info.get("topics_with_message_count") or [])
        ]
    except (OSError, KeyError, TypeError, AttributeError, yaml.YAMLError):
        return None
    return files, topics


@dataclass(frozen=True, slots=True, eq=False)
class Sqlite2Index:
    """A ROS 2 bag folder with SQLite storage, read with the standard library's sqlite3.

    ``rosbags`` builds a typestore and parses the metadata with a pure-Python YAML parser on every open
    (about 0.3 s, longer than reading a short recording); the column types need neither. :meth:`read`
    returns None for a bag this does not handle (MCAP, compression, several storage files it cannot
    find), which the caller then opens with ``rosbags``.

    Attributes
    ----------
    path : Path
        The bag folder.
    files : list of Path
        Its storage files.
    topics : dict of str to str
        Topic -> message type (``pkg/msg/Type``).
    """

    path: Path
    files: list[Path]
    topics: dict[str, str]

    @classmethod
    def read(cls, folder: Path) -> Sqlite2Index | None:
        """The index of the ROS 2 bag folder, or None (see the class notes)."""
        import sqlite3

        info = _ros2_info(folder, "sqlite3")
        if info is None:
            return None
        files = info[0]
        try:
            topics: dict[str, str] = {}
            for f in files:
                with closing(sqlite3.connect(f"file:{f}?mode=ro&immutable=1", uri=True)) as db:
                    for name, msgtype, fmt in db.execute(
                        "SELECT name, type, serialization_format FROM topics"
                    ):
                        if fmt != "cdr" or topics.setdefault(name, msgtype) != msgtype:
                            return None
        except (OSError, sqlite3.Error):
            return None
        return cls(folder, files, topics)

    def topic_times(self) -> dict[str, I64] | None:
        """Every topic's receive times (ns, sorted), without reading a payload; None if a file fails."""
        import sqlite3

        found: dict[str, list[int]] = {t: [] for t in self.topics}
        try:
            for f in self.files:
                with closing(sqlite3.connect(f"file:{f}?mode=ro&immutable=1", uri=True)) as db:
                    query = "SELECT t.name, m.timestamp FROM messages m JOIN topics t ON m.topic_id = t.id"
                    for name, stamp in db.execute(query):
                        found.setdefault(name, []).append(stamp)
        except sqlite3.Error:
            return None
        return {t: np.sort(np.asarray(v, np.int64)) for t, v in found.items()}

    def raw(self, topics: list[str]) -> RawMessages | None:
        """The payloads of the messages on ``topics`` (``conn`` indexes ``topics``), in receive order."""
        import sqlite3

        t, conn, chunks, starts, sizes = [], [], [], [], []
        try:
            for f in self.files:
                with closing(sqlite3.connect(f"file:{f}?mode=ro&immutable=1", uri=True)) as db:
                    ids = {
                        i: topics.index(n)
                        for i, n in db.execute("SELECT id, name FROM topics")
                        if n in topics
                    }
                    if not ids:
                        continue
                    marks = ",".join("?" * len(ids))
                    rows = db.execute(
                        f"SELECT topic_id, timestamp, data FROM messages WHERE topic_id IN ({marks}) "
                        "ORDER BY timestamp, id",
                        tuple(ids),
                    ).fetchall()
                    if not rows:
                        continue
                    n = len(rows)
                    size = np.fromiter((len(r[2]) for r in rows), dtype=np.int64, count=n)
                    t.append(np.fromiter((r[1] for r in rows), dtype=np.int64, count=n))
                    lut = np.zeros(max(ids) + 1, np.int64)
                    for i, k in ids.items():
                        lut[i] = k
                    conn.append(lut[np.fromiter((r[0] for r in rows), dtype=np.int64, count=n)])
                    chunks.append(b"".join([r[2] for r in rows]))
                    starts.append(np.cumsum(size) - size)
                    sizes.append(size)
        except sqlite3.Error:
            return None
        return _assemble(t, conn, chunks, starts, sizes, True, True)


def _fields(block: bytes) -> dict[str, bytes]:
    """The ``name=value`` fields of a ROS 1 record header (each prefixed by its uint32 length)."""
    out, at = {}, 0
    while at + 4 <= len(block):
        (n,) = struct.unpack_from("<I", block, at)
        name, _, value = block[at + 4 : at + 4 + n].partition(b"=")
        out[name.decode("ascii", "replace")] = value
        at += 4 + n
    if at != len(block):
        raise _NotColumns
    return out


def _record(fh: BinaryIO) -> tuple[dict[str, bytes], int, int]:
    """Read a ROS 1 record's header at the file position: (fields, data offset, data length); skips data."""
    head = fh.read(4)
    if len(head) < 4:
        raise _NotColumns
    (n,) = struct.unpack("<I", head)
    block = fh.read(n)
    size = fh.read(4)
    if len(block) < n or len(size) < 4:
        raise _NotColumns
    (length,) = struct.unpack("<I", size)
    at = fh.tell()
    fh.seek(length, 1)
    return _fields(block), at, length


@dataclass(frozen=True, slots=True, eq=False)
class Ros1Index:
    """A ROS 1 bag's connections and message index, read from its index records as arrays.

    ``rosbags`` builds one Python object per message while it opens a ROS 1 bag (about 3 us each, most of
    the time of reading a long recording); the index records are fixed 12-byte entries, read here with
    numpy. :meth:`read` returns None for anything it does not expect (an unindexed, encrypted, truncated or
    damaged bag), and the caller then opens the bag with ``rosbags``, which says what is wrong.

    Attributes
    ----------
    path : Path
    topics : dict of str to str
        Topic -> message type (``pkg/msg/Type``).
    conn_topic : dict of int to str
        Connection id -> topic.
    chunks : list of (int, int, str)
        Each chunk's data offset, stored length and compression.
    time, conn, chunk, offset : (n,) int64
        Every message's receive time (ns), connection id, chunk number and offset in the uncompressed chunk.
    damage : str
        ``""`` for the bag's own index; what is wrong and what was lost for one rebuilt from the chunks of a
        bag without it (:func:`uwbswarm.io.bag_recover.recover_ros1`).
    definitions : dict of str to (str, str)
        Message type -> (its definition, md5sum) as the bag's connection records give them; filled for a
        rebuilt index, whose messages are decoded here with them (rosbags reads them from an intact bag).
    """

    path: Path
    topics: dict[str, str]
    conn_topic: dict[int, str]
    chunks: list[tuple[int, int, str]]
    time: I64
    conn: I64
    chunk: I64
    offset: I64
    damage: str = ""
    definitions: dict[str, tuple[str, str]] = field(default_factory=dict)

    @classmethod
    def read(cls, path: Path) -> Ros1Index | None:
        """The index of the ROS 1 bag at ``path``, or None (see the class notes)."""
        try:
            with path.open("rb") as fh:
                return cls._read(path, fh)
        except (_NotColumns, OSError, struct.error, KeyError, ValueError, UnicodeDecodeError):
            return None

    @classmethod
    def _read(cls, path: Path, fh: BinaryIO) -> Ros1Index | None:
        if fh.readline() != ROS1_MAGIC:
            return None
        head, _, _ = _record(fh)
        if head["op"] != b"\x03" or head.get("encryptor"):
            return None
        (index_pos,) = struct.unpack("<Q", head["index_pos"])
        (n_conn,) = struct.unpack("<I", head["conn_count"])
        (n_chunk,) = struct.unpack("<I", head["chunk_count"])
        if index_pos == 0:
            return None
        fh.seek(index_pos)
        topics: dict[str, str] = {}
        conn_topic: dict[int, str] = {}
        for _ in range(n_conn):
            fields, at, length = _record(fh)
            if fields["op"] != b"\x07":
                return None
            here = fh.tell()
            fh.seek(at)
            data = _fields(fh.read(length))
            fh.seek(here)
            topic = fields["topic"].decode()
            pkg, _, name = data["type"].decode().partition("/")
            (cid,) = struct.unpack("<I", fields["conn"])
            conn_topic[cid] = topic
            topics[topic] = f"{pkg}/msg/{name}"
        infos = []
        for _ in range(n_chunk):
            fields, at, length = _record(fh)
            if fields["op"] != b"\x06":
                return None
            (pos,) = struct.unpack("<Q", fields["chunk_pos"])
            (count,) = struct.unpack("<I", fields["count"])
            infos.append((pos, count))
        if fh.tell() > path.stat().st_size:
            return None  # the file ends inside its last chunk-info record: cut short
        chunks: list[tuple[int, int, str]] = []
        parts: list[npt.NDArray[Any]] = []
        entry = np.dtype([("sec", "<u4"), ("nsec", "<u4"), ("off", "<u4")])
        for k, (pos, count) in enumerate(infos):
            fh.seek(pos)
            fields, at, length = _record(fh)
            if fields["op"] != b"\x05":
                return None
            chunks.append((at, length, fields["compression"].decode()))
            for _ in range(count):
                idx, at, length = _record(fh)
                if idx["op"] != b"\x04" or struct.unpack("<I", idx["ver"])[0] != 1:
                    return None
                here = fh.tell()
                fh.seek(at)
                raw = np.frombuffer(fh.read(length), dtype=entry)
                fh.seek(here)
                (cid,) = struct.unpack("<I", idx["conn"])
                part = np.empty((len(raw), 4), np.int64)
                part[:, 0] = raw["sec"].astype(np.int64) * NS_PER_S + raw["nsec"]
                part[:, 1], part[:, 2], part[:, 3] = cid, k, raw["off"]
                parts.append(part)
        table = np.concatenate(parts) if parts else np.zeros((0, 4), np.int64)
        return cls(path, topics, conn_topic, chunks, table[:, 0], table[:, 1], table[:, 2], table[:, 3])

    def topic_times(self) -> dict[str, I64]:
        """Every topic's receive times (ns, sorted), from the index alone."""
        conns: dict[str, list[int]] = {}
        for c, t in self.conn_topic.items():
            conns.setdefault(t, []).append(c)
        return {t: np.sort(self.time[np.isin(self.conn, conns.get(t, []))]) for t in self.topics}

    def raw(self, topics: list[str]) -> RawMessages | None:
        """The payloads of the messages on ``topics`` (``conn`` indexes ``topics``), in rosbags' order."""
        want = {c: topics.index(t) for c, t in self.conn_topic.items() if t in topics}
        keep = np.isin(self.conn, list(want))
        order = np.lexsort((self.offset[keep], self.chunk[keep], self.time[keep]))
        time, conn = self.time[keep][order], self.conn[keep][order]
        chunk, offset = self.chunk[keep][order], self.offset[keep][order]
        topic_of = np.zeros(max(self.conn_topic, default=0) + 1, np.int64)
        for c, k in want.items():
            topic_of[c] = k
        t, cn, datas, starts, sizes = [], [], [], [], []
        with self.path.open("rb") as fh:
            for k in np.unique(chunk):
                at, length, compression = self.chunks[int(k)]
                fh.seek(at)
                try:
                    data = _decompress(fh.read(length), compression)
                except _NotColumns:
                    return None  # a damaged chunk: rosbags opens the bag and says so
                sel = chunk == k
                got = _records(data, offset[sel])
                if got is None:
                    return None
                begin, size = got
                t.append(time[sel])
                cn.append(topic_of[conn[sel]])
                datas.append(data)
                starts.append(begin)
                sizes.append(size)
        out = _assemble(t, cn, datas, starts, sizes, False, True)
        return out


def _decompress(data: bytes, compression: str) -> bytes:
    """A chunk's records; a chunk that cannot be decompressed (damaged, or an unknown codec) is
    :class:`_NotColumns`."""
    if compression == "none":
        return data
    try:
        if compression == "bz2":
            import bz2

            return bz2.decompress(data)
        if compression == "lz4":
            import lz4.frame  # type: ignore[import-untyped]

            return bytes(lz4.frame.decompress(data))
    except (
        OSError,
        ValueError,
        EOFError,
        RuntimeError,
    ):  # bz2 raises OSError or ValueError, lz4 RuntimeError
        raise _NotColumns from None
    raise _NotColumns


def _records(data: bytes, off: I64) -> tuple[I64, I64] | None:
    """Where the payloads of the message records at ``off`` in a chunk start, and their lengths."""
    raw = np.frombuffer(data, dtype=np.uint8)
    if not len(off):
        return off, off
    if (off + 8 > raw.size).any():
        return None
    header_len = _u32(raw, off)
    # Message records (op=0x02) of one writer share one header layout: op, conn and time fields.
    if (header_len != header_len[0]).any() or not _has_op(raw, off, int(header_len[0]), 2):
        return None
    data_len = _u32(raw, off + 4 + header_len)
    begin = off + 8 + header_len
    if (begin + data_len > raw.size).any():
        return None
    return begin, data_len


class _Cursor:
    """Read the same field of every message at once, walking the payloads' layout."""

    def __init__(self, raw: RawMessages) -> None:
        self.buf, self.cdr = raw.buf, raw.cdr
        self.end = raw.start + raw.size
        self.pos = raw.start.copy()
        if raw.cdr:
            if (
                len(raw)
                and ((raw.size < 4) | (raw.buf[np.minimum(raw.start + 1, raw.buf.size - 1)] != 1)).any()
            ):
                raise _NotColumns
            self.pos += 4  # encapsulation header: CDR little-endian
        self.origin = self.pos.copy()
        # Messages of one size (a topic with one frame_id) form a matrix: one gather, then column slices.
        self.start = raw.start
        self.mat: U8 | None = None
        if len(raw) and (raw.size == raw.size[0]).all():
            self.mat = raw.buf[raw.start[:, None] + np.arange(int(raw.size[0]))]

    def read(self, dtype: str, count: int = 1) -> npt.NDArray[Any]:
        """(n, count) values of one primitive field."""
        dt = np.dtype(dtype)
        if self.cdr:
            self.pos += (-(self.pos - self.origin)) % dt.itemsize
        width = dt.itemsize * count
        if (self.pos + width > self.end).any():
            raise _NotColumns
        rel = self.pos - self.start
        if self.mat is not None and (rel == rel[0]).all():
            block = np.ascontiguousarray(self.mat[:, int(rel[0]) : int(rel[0]) + width])
        else:
            block = np.ascontiguousarray(self.buf[self.pos[:, None] + np.arange(width)])
        self.pos = self.pos + width
        return block.view(dt).reshape(len(self.pos), count)

    def string(self) -> None:
        """Skip a string (its length prefix, then its bytes)."""
        length = self.read("<u4")[:, 0].astype(np.int64)
        self.pos = self.pos + length

    def stamp_ns(self) -> I64:
        """A std_msgs/Header: its stamp in ns; the frame id is skipped."""
        if not self.cdr:
            self.read("<u4")  # seq
        sec = self.read("<i4")[:, 0].astype(np.int64)
        nsec = self.read("<u4")[:, 0].astype(np.int64)
        self.string()
        return sec * NS_PER_S + nsec

    def done(self) -> None:
        """The layout must use each message whole (CDR may pad its end to 4 bytes)."""
        left = self.end - self.pos
        if (left < 0).any() or (left > (3 if self.cdr else 0)).any():
            raise _NotColumns


class _NotColumns(Exception):
    """The payloads do not have the layout of their type (caught, and said as a DatasetError)."""


def decode_columns(raw: RawMessages, msgtype: str) -> dict[str, npt.NDArray[Any]]:
    """The fields uwbswarm uses, one array each, of messages that are all of ``msgtype``.

    Returns
    -------
    dict
        Every type: ``stamp_ns`` (n,) int64. Range: ``range_m`` (n,) float32. Pose types: ``position``
        (n, 3) and ``orientation`` (n, 4, x y z w) float64; PoseWithCovarianceStamped and Odometry also
        ``covariance`` (n, 36) float64.

    Raises
    ------
    DatasetError
        When the payloads do not have the type's layout (a truncated or foreign message).
    """
    if msgtype not in COLUMN_TYPES:
        raise DatasetError(f"no column layout for {msgtype}")
    try:
        cur = _Cursor(raw)
        out: dict[str, npt.NDArray[Any]] = {"stamp_ns": cur.stamp_ns()}
        if msgtype == RANGE:
            cur.read("u1")  # radiation_type
            cur.read("<f4", 3)  # field_of_view, min_range, max_range
            out["range_m"] = cur.read("<f4")[:, 0].copy()
        else:
            if msgtype == ODOMETRY:
                cur.string()  # child_frame_id
            out["position"] = cur.read("<f8", 3).copy()
            out["orientation"] = cur.read("<f8", 4).copy()
            if msgtype != POSE:
                out["covariance"] = cur.read("<f8", 36).copy()
            if msgtype == ODOMETRY:
                cur.read("<f8", 6 + 36)  # twist and its covariance
        cur.done()
    except _NotColumns:
        raise DatasetError(
            f"{msgtype} messages do not have that type's layout (truncated or foreign)"
        ) from None
    return out
