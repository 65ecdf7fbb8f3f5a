"""A ROS 1 bag without its index: a recording killed before it closed, or a copy cut short, read anyway.

``rosbag record`` writes the bag's index (its connection and chunk-info records) when it closes. A recorder
killed by a flat battery or a SIGKILL leaves a bag with ``index_pos`` 0, and a copy or download that stopped
leaves one whose index lies past its end. ``rosbags`` refuses both ("reindex before reading"), and a user in
the field has no ROS install to run ``rosbag reindex`` with. So this walks the chunks from the start, as
``rosbag reindex`` does, and builds the same :class:`~uwbswarm.io.bagcols.Ros1Index` the intact index gives:

* every message of every complete chunk (a chunk record holds the connection records of the topics first
  written in it, then the message records; its index-data records follow it and are skipped);
* of a last chunk cut short, every complete message if it is uncompressed (a compressed chunk cannot be
  decompressed in part, so it is lost);
* what was lost is said in the index's ``damage`` text, which the readers log as a warning.

By hand because no maintained Python library reads an unindexed ROS 1 bag. Layout: the ROS bag format 2.0
(records of ``uint32 header_len``, ``name=value`` header fields, ``uint32 data_len``, data; op 0x03 the bag
header, 0x05 a chunk, 0x04 index data, 0x07 a connection, 0x02 a message, 0x06 chunk info).
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import BinaryIO

import numpy as np

from uwbswarm.io.bagcols import NS_PER_S, ROS1_MAGIC, Ros1Index, _decompress, _fields, _NotColumns, _record

__all__ = ["recover_ros1"]


#: A message record's header as rosbag (C++) and rosbags write it: its three fields op, conn and time in one
#: of two orders, 38 bytes. Its first 8 bytes tell the order: (offset of the conn value, of the op byte, of
#: the time field), within the header. Any other header is parsed field by field.
_MESSAGE_HEAD_LEN = 38
_MESSAGE_HEADS = {
    struct.pack("<I", 4) + b"op=\x02": (17, 7, 25),  # op, conn, time (rosbags)
    struct.pack("<I", 9) + b"conn": (9, 20, 25),  # conn, op, time (rosbag)
}
_HEADS = np.array([np.frombuffer(k, np.uint8) for k in _MESSAGE_HEADS], np.uint8)
_LAYOUTS = np.array(list(_MESSAGE_HEADS.values()), np.int64)
_TIME_FIELD = np.frombuffer(b"time=", np.uint8)


#: A connection: (topic, message type, its definition, its md5sum).
_Conn = tuple[str, str, str, str]


def _connection(head: dict[str, bytes], data: bytes) -> tuple[int, _Conn]:
    """(id, (topic, type, definition, md5sum)) of a connection record (its header fields and its data's
    fields; a record without a definition gives "")."""
    fields = _fields(data)
    pkg, _, name = fields["type"].decode().partition("/")
    text = fields.get("message_definition", b"").decode()
    md5 = fields.get("md5sum", b"").decode()
    return struct.unpack("<I", head["conn"])[0], (head["topic"].decode(), f"{pkg}/msg/{name}", text, md5)


def _message_candidates(buf: np.ndarray) -> tuple[np.ndarray, ...]:
    """Every place in a chunk's data (uint8) where a message record with one of the 38-byte headers of
    :data:`_MESSAGE_HEADS` could begin, tested as the walk tests a record (header length, field layout, op
    byte, ``time=``, the record inside the data), all at once: (start, end, time ns, connection id), sorted
    by start. A place inside another record's data can pass too (payload bytes that happen to look like a
    header); :func:`_walk` only ever starts at the end of a record, so it never takes one."""
    n = len(buf)
    at = np.flatnonzero(buf[: max(n - 8 - _MESSAGE_HEAD_LEN, 0)] == _MESSAGE_HEAD_LEN)
    at = at[(buf[at + 1] == 0) & (buf[at + 2] == 0) & (buf[at + 3] == 0)]
    head = buf[at[:, None] + np.arange(4, 12)]
    kind = np.full(len(at), -1)
    for k, prefix in enumerate(_HEADS):
        kind[(head == prefix).all(axis=1)] = k
    at, kind = at[kind >= 0], kind[kind >= 0]
    conn_at, op_at, time_at = _LAYOUTS[kind].T
    ok = (buf[at + 4 + op_at] == 2) & (buf[(at + 4 + time_at)[:, None] + np.arange(5)] == _TIME_FIELD).all(1)
    at, conn_at, time_at = at[ok], conn_at[ok], time_at[ok]

    def u32(i: np.ndarray) -> np.ndarray:
        return buf[i[:, None] + np.arange(4)].astype(np.int64) @ (1 << (8 * np.arange(4, dtype=np.int64)))

    end = at + 8 + _MESSAGE_HEAD_LEN + u32(at + 4 + _MESSAGE_HEAD_LEN)
    inside = end <= n
    at, end, conn_at, time_at = at[inside], end[inside], conn_at[inside], time_at[inside]
    return at, end, u32(at + 9 + time_at) * NS_PER_S + u32(at + 13 + time_at), u32(at + 4 + conn_at)


def _walk(data: bytes) -> tuple[dict[int, _Conn], np.ndarray, int]:
    """The records of a chunk's data: connections (id -> topic, type, definition, md5sum), messages ((R, 3)
    int64 of time ns, connection id and offset of the record) and how many bytes of ``data`` hold whole
    records (the walk stops at the first that is none: cut short, or bytes that are no records, such as the
    zeros a power cut leaves).

    Each record's length says where the next begins, so the walk is sequential; but the message records
    with the usual headers are found all at once (:func:`_message_candidates`), and a run of them, each
    beginning where the last ended, is taken in one step. Only the other records (connections, other
    headers) are parsed one by one."""
    conns: dict[int, _Conn] = {}
    start, end, t, c = _message_candidates(np.frombuffer(data, np.uint8))
    # Where a run of candidates breaks: the next candidate does not begin where this one ends.
    breaks = np.flatnonzero(np.append(end[:-1] != start[1:], True))
    runs: list[tuple[int, int]] = []  # candidate rows [first, last] taken
    rows: list[tuple[int, int, int]] = []  # messages with other headers
    at = 0
    while at + 8 <= len(data):
        first = int(np.searchsorted(start, at))
        if first < len(start) and start[first] == at:
            last = int(breaks[np.searchsorted(breaks, first)])
            runs.append((first, last))
            at = int(end[last])
            continue
        (n,) = struct.unpack_from("<I", data, at)
        if n == 0 or at + 8 + n > len(data):
            break
        (length,) = struct.unpack_from("<I", data, at + 4 + n)
        stop = at + 8 + n + length
        if stop > len(data):
            break
        try:
            head = _fields(data[at + 4 : at + 4 + n])
            if head.get("op") == b"\x07":
                k, conns[k] = _connection(head, data[at + 8 + n : stop])
            elif head.get("op") == b"\x02":
                sec, nsec = struct.unpack("<II", head["time"])
                rows.append((sec * NS_PER_S + nsec, struct.unpack("<I", head["conn"])[0], at))
            else:
                break  # a chunk holds connection and message records only
        except (_NotColumns, KeyError, struct.error, UnicodeDecodeError):
            break
        at = stop
    taken = np.concatenate([np.arange(a, b + 1) for a, b in runs]) if runs else np.zeros(0, np.int64)
    fast = np.column_stack([t[taken], c[taken], start[taken]])
    msgs = np.concatenate([fast, np.array(rows, np.int64).reshape(-1, 3)])
    return conns, msgs[np.argsort(msgs[:, 2], kind="stable")], at


def _index_whole(fh: BinaryIO, index_pos: int, n_records: int) -> bool:
    """Whether the file holds all ``n_records`` records of the index at ``index_pos`` (else it was cut
    inside its index)."""
    size = fh.seek(0, 2)
    fh.seek(index_pos)
    try:
        for _ in range(n_records):
            _, at, length = _record(fh)
            if size < at + length:
                return False
            fh.seek(at + length)
    except _NotColumns:
        return False
    return True


def recover_ros1(path: Path) -> Ros1Index | None:
    """The index of a ROS 1 bag rebuilt from its chunks (see the module notes), with ``damage`` saying why
    and what was lost; None for a file that is no ROS 1 bag, an encrypted one, or one whose index is all
    there (damaged in some other way: rosbags says how)."""
    size = path.stat().st_size
    try:
        with path.open("rb") as fh:
            if fh.readline() != ROS1_MAGIC:
                return None
            head, at, length = _record(fh)
            if head["op"] != b"\x03" or head.get("encryptor"):
                return None
            (index_pos,) = struct.unpack("<Q", head["index_pos"])
            n_index = sum(struct.unpack("<I", head[k])[0] for k in ("conn_count", "chunk_count"))
            if 0 < index_pos < size and _index_whole(fh, index_pos, n_index):
                return None
            fh.seek(at + length)
            conn_topic, topics, definitions, chunks, rows, lost = _chunks(fh, size)
    except (OSError, struct.error, KeyError, ValueError, UnicodeDecodeError, _NotColumns):
        return None
    if index_pos == 0:
        why = "has no index (index_pos 0: the recording did not close)"
    elif index_pos >= size:
        why = f"ends at byte {size}, before its index at byte {index_pos} (cut short)"
    else:
        why = f"ends at byte {size}, inside its index from byte {index_pos} (cut short)"
    table = np.concatenate(rows) if rows else np.zeros((0, 4), np.int64)
    named = np.isin(table[:, 1], list(conn_topic))
    if not named.all():
        lost.append(f"{int((~named).sum())} messages of connections the bag no longer names")
        table = table[named]
    damage = (
        f"{path}: the bag {why}; read from its chunks as rosbag reindex would: {len(table)} messages in "
        f"{len(chunks)} chunks" + (f"; lost {', '.join(lost)}" if lost else "")
    )
    t, c, k, off = table.T
    return Ros1Index(path, topics, conn_topic, chunks, t, c, k, off, damage, definitions)


def _chunks(
    fh: BinaryIO, size: int
) -> tuple[
    dict[int, str],
    dict[str, str],
    dict[str, tuple[str, str]],
    list[tuple[int, int, str]],
    list[np.ndarray],
    list[str],
]:
    """Walk the records after the bag header: every chunk's messages, the connections of the chunks and of
    what the index section still holds (id -> topic, topic -> type, type -> (definition, md5sum)), and what
    was lost (a chunk that is not records, or that cannot be decompressed, is skipped and said; the walk
    stops at the cut)."""
    conn_topic: dict[int, str] = {}
    topics: dict[str, str] = {}
    definitions: dict[str, tuple[str, str]] = {}
    chunks: list[tuple[int, int, str]] = []
    rows: list[np.ndarray] = []
    lost: list[str] = []
    while (start := fh.tell()) < size:
        try:
            fields, at, length = _record(fh)
        except _NotColumns:
            break  # the file ends in a record's header: what it held is after the cut
        op = fields.get("op")
        if op == b"\x07":  # a connection record of the index section: names the chunks' connections too
            fh.seek(at)
            try:
                c, (topic, msgtype, text, md5) = _connection(fields, fh.read(length))
                conn_topic.setdefault(c, topic)
                topics.setdefault(topic, msgtype)
                if text:
                    definitions.setdefault(msgtype, (text, md5))
            except (_NotColumns, KeyError, struct.error, UnicodeDecodeError):
                pass  # cut or damaged: the chunks' own connection records stand
            fh.seek(at + length)
            continue
        if op != b"\x05":
            continue  # index data, chunk info
        compression = fields["compression"].decode()
        fh.seek(at)
        # An open chunk's header still says 0 bytes (the recorder writes its size when it closes it): its
        # data is the rest of the file.
        data = fh.read(length or -1)
        whole = len(data) == length and length > 0
        if not whole and compression != "none":
            lost.append(f"the {compression} chunk cut short at byte {start}")
            break
        try:
            raw = _decompress(data, compression)
        except _NotColumns:
            lost.append(f"the {compression} chunk at byte {start}, which cannot be decompressed")
            fh.seek(at + length)
            continue
        conns, msgs, used = _walk(raw)
        for c, (topic, msgtype, text, md5) in conns.items():
            conn_topic[c] = topic
            topics[topic] = msgtype
            if text:
                definitions[msgtype] = (text, md5)
        rows.append(np.column_stack([msgs[:, :2], np.full(len(msgs), len(chunks)), msgs[:, 2]]))
        chunks.append((at, length if whole else len(data), compression))
        if used < len(raw) or not whole:
            # A chunk cut short loses what its size says it held past its last whole message; an open
            # chunk (size 0) the bytes after it; a whole one the bytes that are no records.
            left = (length if length and not whole else len(raw)) - used
            what = "that are no records" if whole else "past its last whole message"
            if left > 0:
                lost.append(f"the last {left} bytes of the chunk at byte {start}, {what}")
        if not whole:
            break
        fh.seek(at + length)
    return conn_topic, topics, definitions, chunks, rows, lost
