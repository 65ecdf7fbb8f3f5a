"""MCAP bags in bulk: the payloads of chosen topics gathered through the file's own indexes.

The ROS 2 MCAP storage plugin writes a summary section (Schema, Channel and ChunkIndex records) and, after
each Chunk, its MessageIndex records. :class:`McapIndex` finds the chunks through the former and the messages
inside each (decompressed) chunk through the latter, gathered with numpy, into the ``RawMessages`` that
``decode_columns`` decodes, as ``Ros1Index`` and ``Sqlite2Index`` do for the other containers (all in
:mod:`uwbswarm.io.bagcols`, which says why this is done by hand). A file it does not handle (no summary or
message index, another codec or profile, an index that does not match its chunk) gives None, and the bag is
read through ``rosbags`` instead.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from uwbswarm.errors import DatasetError
from uwbswarm.io.bagcols import I64, RawMessages, _assemble, _cat, _NotColumns, _ros2_info, _uint

__all__ = ["MCAP_MAGIC", "McapIndex"]


class _Op(IntEnum):
    """MCAP record opcodes (the specification's names)."""

    HEADER = 0x01
    FOOTER = 0x02
    SCHEMA = 0x03
    CHANNEL = 0x04
    MESSAGE = 0x05
    CHUNK = 0x06
    MESSAGE_INDEX = 0x07
    CHUNK_INDEX = 0x08


MCAP_MAGIC = b"\x89MCAP0\r\n"
#: opcode, length, then summary_start u64, summary_offset_start u64, summary_crc u32, then the magic.
_FOOTER_SIZE = 1 + 8 + 20 + len(MCAP_MAGIC)
#: A Message record's body before its data: channel_id u16, sequence u32, log_time u64, publish_time u64.
_MESSAGE_HEAD = 2 + 4 + 8 + 8
_RECORD_HEAD = 1 + 8  # opcode, uint64 body length
#: Records a chunk may hold (the specification: schemas, channels and messages).
_CHUNK_OPS = frozenset({_Op.SCHEMA, _Op.CHANNEL, _Op.MESSAGE})


class _Fields:
    """The little-endian fields of one MCAP record body, read in order (past its end is _NotColumns)."""

    def __init__(self, body: bytes) -> None:
        self.body, self.at = body, 0

    def uint(self, fmt: str) -> int:
        n = struct.calcsize(fmt)
        if self.at + n > len(self.body):
            raise _NotColumns
        (value,) = struct.unpack_from(fmt, self.body, self.at)
        self.at += n
        return int(value)

    def take(self, n: int) -> bytes:
        if n < 0 or self.at + n > len(self.body):
            raise _NotColumns
        self.at += n
        return self.body[self.at - n : self.at]

    def blob(self) -> bytes:
        """``uint32 length`` + bytes (a string, a map or an array)."""
        return self.take(self.uint("<I"))

    def string(self) -> str:
        return self.blob().decode()


def _mcap_records(block: bytes, at: int = 0, end: int | None = None) -> Iterator[tuple[int, bytes]]:
    """(opcode, body) of the records that tile ``block[at:end]`` exactly."""
    end = len(block) if end is None else end
    while at < end:
        if at + _RECORD_HEAD > end:
            raise _NotColumns
        op, n = struct.unpack_from("<BQ", block, at)
        at += _RECORD_HEAD
        if at + n > end:
            raise _NotColumns
        yield op, block[at : at + n]
        at += n


@dataclass(frozen=True, slots=True)
class _McapChunk:
    """One ChunkIndex record: the chunk's log-time span (ns), where its record and message index lie."""

    start_ns: int
    end_ns: int
    offset: int
    length: int
    index_channels: frozenset[int]
    index_length: int
    compression: str


@dataclass(frozen=True, slots=True)
class _McapFile:
    """One ``.mcap`` storage file: channel id -> topic (the channels the bag's metadata lists), its chunks."""

    path: Path
    channels: dict[int, str]
    chunks: list[_McapChunk]

    @classmethod
    def read(cls, path: Path, topics: dict[str, str]) -> _McapFile | None:
        """The file's summary (schemas, channels, chunk index), or None without one or for another layout."""
        with path.open("rb") as fh:
            head = fh.read(len(MCAP_MAGIC) + _RECORD_HEAD)
            if len(head) < len(MCAP_MAGIC) + _RECORD_HEAD or head[: len(MCAP_MAGIC)] != MCAP_MAGIC:
                return None
            op, n = struct.unpack_from("<BQ", head, len(MCAP_MAGIC))
            if op != _Op.HEADER or _Fields(fh.read(n)).string() != "ros2":  # the profile rosbags reads
                return None
            data_start = fh.tell()
            size = fh.seek(0, 2)
            if size < data_start + _FOOTER_SIZE:
                return None
            fh.seek(size - _FOOTER_SIZE)
            foot = fh.read(_FOOTER_SIZE)
            op, n, summary_start = struct.unpack_from("<BQQ", foot)
            if op != _Op.FOOTER or n != 20 or foot[-len(MCAP_MAGIC) :] != MCAP_MAGIC:
                return None
            if not data_start <= summary_start <= size - _FOOTER_SIZE:  # 0: no summary section
                return None
            fh.seek(summary_start)
            summary = fh.read(size - _FOOTER_SIZE - summary_start)
        schemas: dict[int, str] = {}
        channels: dict[int, str] = {}
        chunks: list[_McapChunk] = []
        for op, body in _mcap_records(summary):
            f = _Fields(body)
            if op == _Op.SCHEMA:
                key = f.uint("<H")
                schemas[key] = f.string()
            elif op == _Op.CHANNEL:
                key, schema = f.uint("<H"), f.uint("<H")
                topic, encoding = f.string(), f.string()
                if encoding != "cdr" or schema not in schemas:
                    return None
                if topic in topics:  # rosbags reads the topics of metadata.yaml only
                    if schemas[schema] != topics[topic]:
                        return None
                    channels[key] = topic
            elif op == _Op.CHUNK_INDEX:
                start, end, offset, length = (f.uint("<Q") for _ in range(4))
                offsets = f.blob()
                if len(offsets) % 10:
                    return None
                index = frozenset(struct.unpack_from("<H", offsets, k)[0] for k in range(0, len(offsets), 10))
                index_length = f.uint("<Q")
                compression = f.string()
                f.uint("<Q")  # compressed_size: the chunk record says it again
                uncompressed = f.uint("<Q")
                if compression not in _MCAP_CODECS or (uncompressed and not index):
                    return None  # an unknown codec, or messages without a message index
                chunks.append(_McapChunk(start, end, offset, length, index, index_length, compression))
        if not chunks:
            return None  # unchunked or empty: rosbags reads it by a scan of its records
        return cls(path, channels, sorted(chunks, key=lambda c: c.offset))

    def topic_times(self) -> dict[str, list[I64]]:
        """Per topic, the log times (ns) of its messages in each chunk, from the chunks' message indexes."""
        out: dict[str, list[I64]] = {}
        with self.path.open("rb") as fh:
            for chunk in self.chunks:
                fh.seek(chunk.offset + chunk.length)
                for op, body in _mcap_records(fh.read(chunk.index_length)):
                    if op != _Op.MESSAGE_INDEX:
                        raise _NotColumns
                    f = _Fields(body)
                    channel = f.uint("<H")
                    entries = np.frombuffer(f.blob(), dtype=[("t", "<u8"), ("off", "<u8")])
                    if channel in self.channels:
                        out.setdefault(self.channels[channel], []).append(entries["t"].astype(np.int64))
        return out

    def raw(self, topics: list[str]) -> list[tuple[bytes, I64, I64, I64, I64]]:
        """Per chunk with messages on ``topics``: its bytes, log times, topic indexes, payload starts and
        sizes."""
        want = {c: topics.index(t) for c, t in self.channels.items() if t in topics}
        if not want:
            return []
        topic_of = np.zeros(max(want) + 1, np.int64)
        for c, k in want.items():
            topic_of[c] = k
        ids = np.fromiter(want, dtype=np.int64)
        out = []
        with self.path.open("rb") as fh:
            for chunk in self.chunks:
                if chunk.index_channels.isdisjoint(want):
                    continue  # as rosbags: a chunk whose message index lists none of the channels is skipped
                got = _mcap_chunk(fh, chunk, ids)
                if got is not None:
                    data, t, chan, begin, size = got
                    out.append((data, t, topic_of[chan], begin, size))
        return out


def _mcap_chunk(fh: BinaryIO, chunk: _McapChunk, ids: I64) -> tuple[bytes, I64, I64, I64, I64] | None:
    """The messages of channels ``ids`` in one chunk: (chunk bytes, log times, channel ids, payload starts,
    sizes) in record order, found by the chunk's message index; None when it holds none of them."""
    fh.seek(chunk.offset + chunk.length)
    block = fh.read(chunk.index_length)
    offs, chans = [], []
    for op, body in _mcap_records(block):
        if op != _Op.MESSAGE_INDEX:
            raise _NotColumns
        f = _Fields(body)
        channel = f.uint("<H")
        entries = np.frombuffer(f.blob(), dtype=[("t", "<u8"), ("off", "<u8")])
        offs.append(entries["off"].astype(np.int64))
        chans.append(np.full(len(entries), channel, np.int64))
    off, chan = _cat(offs), _cat(chans)
    if not np.isin(chan, ids).any():
        return None
    fh.seek(chunk.offset)
    head = fh.read(_RECORD_HEAD + 28)
    if len(head) < _RECORD_HEAD + 28:
        raise _NotColumns
    op, n, _start, _end, uncompressed, crc = struct.unpack("<BQQQQI", head)
    if n < 28 + 4 + 8:  # the fields above, then a compression string and the records' length
        raise _NotColumns
    f = _Fields(fh.read(n - 28))
    if op != _Op.CHUNK or f.string() != chunk.compression:
        raise _NotColumns
    compressed = f.take(f.uint("<Q"))
    try:
        data = _mcap_decompress(compressed, chunk.compression, uncompressed)
    except _NotColumns:
        raise DamagedChunk(chunk.offset) from None  # a known codec that rejects its input
    # rosbags checks a non-zero CRC too; zlib's crc32 costs about 1 ms per MB of records.
    if crc and zlib.crc32(data) != crc:
        raise DamagedChunk(chunk.offset)
    try:
        return _indexed(data, off, chan, ids, chunk)
    except _NotColumns:
        if not _tiles(data):
            # The records themselves are broken (a chunk whose codec keeps no checksum, as zstd frames
            # written without one, decompresses damage to garbage of the right size): rosbags would read
            # what it can of it and say nothing, so this is an error, not a case for the fallback.
            raise DamagedChunk(chunk.offset) from None
        raise  # the records are sound and the index is what disagrees: rosbags walks the records


class DamagedChunk(Exception):
    """An MCAP chunk whose decompressed records do not tile it (raised with the chunk's file offset)."""

    def __init__(self, offset: int) -> None:
        super().__init__(offset)
        self.offset = offset


def _tiles(data: bytes) -> bool:
    """Whether the records of a chunk tile it exactly, each with an opcode of the specification."""
    try:
        return all(op in _CHUNK_OPS for op, _ in _mcap_records(data))
    except _NotColumns:
        return False


def _indexed(
    data: bytes, off: I64, chan: I64, ids: I64, chunk: _McapChunk
) -> tuple[bytes, I64, I64, I64, I64]:
    """The indexed messages of channels ``ids`` in a chunk's decompressed records (see :func:`_mcap_chunk`);
    _NotColumns when the index does not match the records."""
    raw = np.frombuffer(data, dtype=np.uint8)
    order = np.argsort(off, kind="stable")
    off, chan = off[order], chan[order]
    if (off < 0).any() or (off + _RECORD_HEAD + _MESSAGE_HEAD > raw.size).any():
        raise _NotColumns
    length = _uint(raw, off + 1, "<u8")
    end = off + _RECORD_HEAD + length
    if (raw[off] != _Op.MESSAGE).any() or (length < _MESSAGE_HEAD).any() or (end > raw.size).any():
        raise _NotColumns
    if (_uint(raw, off + _RECORD_HEAD, "<u2") != chan).any():
        raise _NotColumns
    # Every record of the chunk is an indexed message or lies between them and is no message: what rosbags
    # would read by walking the records is what the index gives.
    gap_from, gap_to = np.concatenate([[0], end]), np.concatenate([off, [raw.size]])
    if (gap_to < gap_from).any():
        raise _NotColumns
    for a, b in zip(gap_from[gap_to > gap_from].tolist(), gap_to[gap_to > gap_from].tolist(), strict=True):
        if any(op == _Op.MESSAGE for op, _ in _mcap_records(data, a, b)):
            raise _NotColumns
    sel = np.isin(chan, ids)
    off, chan, length = off[sel], chan[sel], length[sel]
    t = _uint(raw, off + _RECORD_HEAD + 6, "<u8")
    # rosbags yields a chunk's messages inside the log-time span its ChunkIndex states.
    keep = (t >= chunk.start_ns) & (t <= chunk.end_ns)
    begin = off + _RECORD_HEAD + _MESSAGE_HEAD
    return data, t[keep], chan[keep], begin[keep], (length - _MESSAGE_HEAD)[keep]


def _mcap_decompress(data: bytes, compression: str, size: int) -> bytes:
    """A chunk's records, ``size`` bytes; a codec that rejects its input, or another size, is _NotColumns."""
    try:
        out = _MCAP_CODECS[compression](data)
    except (RuntimeError, ValueError, _zstd().ZstdError) as err:
        raise _NotColumns from err
    if len(out) != size:
        raise _NotColumns
    return out


def _zstd() -> Any:
    """The zstd module: the standard library's from Python 3.14, else its backport (a rosbags dependency)."""
    try:
        from compression import zstd  # type: ignore[import-not-found]
    except ImportError:
        from backports import zstd  # type: ignore[import-not-found,no-redef]
    return zstd


def _lz4(data: bytes) -> bytes:
    import lz4.frame  # type: ignore[import-untyped]

    return bytes(lz4.frame.decompress(data))


#: MCAP chunk compression -> its decompressor.
_MCAP_CODECS: dict[str, Callable[[bytes], bytes]] = {
    "": bytes,
    "lz4": _lz4,
    "zstd": lambda data: bytes(_zstd().decompress(data)),
}


@dataclass(frozen=True, slots=True, eq=False)
class McapIndex:
    """A ROS 2 bag folder with MCAP storage, read from each file's summary and its chunks' message indexes.

    ``rosbags`` walks every record of every chunk in Python and yields one message per call (about 1e5
    messages/s here). The summary section at the end of an MCAP file lists its schemas, channels and
    chunks (ChunkIndex records); after each chunk, MessageIndex records give every message's offset in the
    decompressed chunk, so a chunk's message records are read at once with numpy: opcode, length, channel,
    log time. The log time is the receive time (what rosbags yields), and the order is rosbags' (by log
    time, ties in chunk order then record order). A chunk's CRC is checked when the writer stored one, as
    rosbags does. :meth:`read` and :meth:`raw` return None for anything else (no summary or chunk index,
    a chunk without message index, an unknown codec, a profile other than ``ros2``, a non-CDR channel, a
    record layout that does not tile a chunk exactly, a truncated file), and the caller then reads the bag
    with ``rosbags``, which says what is wrong.

    The records read (little-endian; a record is ``opcode u8, length u64, body``; ``str`` is ``u32 length``
    + UTF-8, a map or array ``u32 byte length`` + entries):

    =================  ===================================================================================
    record (opcode)    body
    =================  ===================================================================================
    magic              ``\\x89MCAP0\\r\\n`` at both ends of the file
    Header (0x01)      profile str (``ros2``), library str
    Footer (0x02)      summary_start u64 (0: none), summary_offset_start u64, summary_crc u32
    Schema (0x03)      id u16, name str (the message type), encoding str, data (u32 + bytes)
    Channel (0x04)     id u16, schema_id u16, topic str, message_encoding str (``cdr``), metadata map
    Message (0x05)     channel_id u16, sequence u32, log_time u64, publish_time u64, data (to the end)
    Chunk (0x06)       message_start_time u64, message_end_time u64, uncompressed_size u64,
                       uncompressed_crc u32 (0: none), compression str (``""``, ``lz4``, ``zstd``),
                       records (u64 length + bytes)
    MessageIndex 0x07  channel_id u16, array of (log_time u64, offset u64 in the uncompressed chunk)
    ChunkIndex (0x08)  message_start_time u64, message_end_time u64, chunk_start_offset u64,
                       chunk_length u64, message_index_offsets map<u16, u64>, message_index_length u64,
                       compression str, compressed_size u64, uncompressed_size u64
    =================  ===================================================================================

    Attributes
    ----------
    path : Path
        The bag folder.
    files : list of _McapFile
        Its storage files, in the metadata's order.
    topics : dict of str to str
        Topic -> message type (``pkg/msg/Type``), as ``metadata.yaml`` lists them.
    """

    path: Path
    files: list[_McapFile]
    topics: dict[str, str]

    @classmethod
    def read(cls, folder: Path) -> McapIndex | None:
        """The index of the ROS 2 MCAP bag folder, or None (see the class notes)."""
        info = _ros2_info(folder, "mcap")
        if info is None:
            return None
        paths, listed = info
        topics: dict[str, str] = {}
        for name, msgtype, fmt in listed:
            if fmt != "cdr" or topics.setdefault(name, msgtype) != msgtype:
                return None
        files = []
        try:
            for path in paths:
                f = _McapFile.read(path, topics)
                if f is None:
                    return None
                files.append(f)
        except (_NotColumns, OSError, struct.error, UnicodeDecodeError):
            return None
        return cls(folder, files, topics)

    def topic_times(self) -> dict[str, I64] | None:
        """Every topic's log times (ns, sorted), from the message indexes alone; None for a layout this does
        not read."""
        found: dict[str, list[I64]] = {t: [] for t in self.topics}
        try:
            for f in self.files:
                for topic, parts in f.topic_times().items():
                    found.setdefault(topic, []).extend(parts)
        except (_NotColumns, OSError, struct.error, UnicodeDecodeError):
            return None
        return {t: np.sort(_cat(v)) for t, v in found.items()}

    def raw(self, topics: list[str]) -> RawMessages | None:
        """The payloads of the messages on ``topics`` (``conn`` indexes ``topics``), in rosbags' order."""
        try:
            parts = [part for f in self.files for part in f.raw(topics)]
        except DamagedChunk as err:
            raise DatasetError(
                f"{self.path}: cannot read the bag: the MCAP chunk at byte {err.offset} is damaged (its "
                "records do not fit together)"
            ) from None
        except (_NotColumns, OSError, struct.error, UnicodeDecodeError):
            return None
        chunks = [p[0] for p in parts]
        t, conn = [p[1] for p in parts], [p[2] for p in parts]
        starts, sizes = [p[3] for p in parts], [p[4] for p in parts]
        return _assemble(t, conn, chunks, starts, sizes, True, True)
