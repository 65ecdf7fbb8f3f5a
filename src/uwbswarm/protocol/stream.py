"""Incremental NLink decoding with byte-level resynchronisation.

:class:`StreamDecoder` follows the resynchronisation scheme of the vendor's generic extractor
(nlink-protocol.md, "How the vendor resynchronises a byte stream"), with the stall it suffers fixed:

1. New bytes are appended to a carry-over buffer; numpy finds every NLink header pair among them.
2. Candidates are walked in stream order; one that starts inside the last accepted frame is skipped.
3. A candidate's length is the type's fixed length, or the uint16 at bytes 2..3, rejected when outside the
   type's bounds (:data:`~uwbswarm.protocol.wire.SPECS`, capped so that a false header with a bogus length
   cannot hold the stream for long).
4. A candidate not yet complete is remembered as pending and the walk goes on, so later complete frames are
   never held back by it.
5. A complete candidate is verified (0xEE tail, or the sum) and decoded; one that fails is counted and *not
   consumed*: the walk resumes at the next header candidate, which is the byte-level resync.
6. The buffer keeps bytes from the earliest pending candidate, or else only the last byte (half of a header
   pair split across reads).

The decoder never raises on input bytes and never returns a frame that fails its check. Its counters satisfy
``bytes_in == frame_bytes + bytes_skipped + truncated_tail_bytes + pending_bytes`` at every moment.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from uwbswarm.errors import FrameError
from uwbswarm.protocol.frames import FRAME_CLASSES, Frame
from uwbswarm.protocol.wire import ANCHOR_TAIL, SPECS, FrameType

__all__ = ["StreamDecoder", "StreamResult", "StreamStats", "decode_stream", "header_candidates"]

_BY_CODE: dict[int, FrameType] = {t.value: t for t in FrameType}
# Header pairs as little-endian uint16 codes (first byte low): a lookup table makes the scan one numpy pass.
_PAIR_LUT = np.zeros(1 << 16, dtype=bool)
for _t in FrameType:
    _PAIR_LUT[(_t.value >> 8) | (_t.value & 0xFF) << 8] = True
_FIRST_LUT = np.zeros(256, dtype=bool)
_FIRST_LUT[[t.value >> 8 for t in FrameType]] = True


def header_candidates(data: bytes | bytearray | memoryview, start: int = 0) -> list[int]:
    """Offsets ``p >= start`` where ``data[p], data[p+1]`` is an NLink header pair, ascending."""
    n = len(data)
    if n - start < 2:
        return []
    a = np.frombuffer(data, dtype=np.uint8, count=n - start, offset=start)
    first = np.flatnonzero(_FIRST_LUT[a[:-1]])
    if first.size == 0:
        return []
    codes = a[first].astype(np.uint16) | a[first + 1].astype(np.uint16) << 8
    hits: list[int] = (first[_PAIR_LUT[codes]] + start).tolist()
    return hits


@dataclass(frozen=True, slots=True)
class StreamStats:
    """Counters of a :class:`StreamDecoder` (a snapshot).

    Attributes
    ----------
    bytes_in : int
        Bytes fed so far.
    frames : int
        Frames returned.
    frames_by_type : dict of str to int
        Frames returned per :class:`FrameType` name.
    frame_bytes : int
        Bytes that belong to returned frames.
    bytes_skipped : int
        Bytes dropped as not part of any valid frame (garbage, corrupted frames).
    failed_checks : int
        Complete candidates that failed their check (tail or sum) or whose blocks contradict the length.
    bad_lengths : int
        Candidates whose length field was outside the type's bounds.
    truncated_tail_bytes : int
        Bytes of an incomplete frame left at :meth:`StreamDecoder.flush`.
    pending_bytes : int
        Bytes held in the buffer waiting for more input.
    """

    bytes_in: int = 0
    frames: int = 0
    frames_by_type: dict[str, int] = field(default_factory=dict)
    frame_bytes: int = 0
    bytes_skipped: int = 0
    failed_checks: int = 0
    bad_lengths: int = 0
    truncated_tail_bytes: int = 0
    pending_bytes: int = 0


class StreamDecoder:
    """Decode NLink frames from bytes arriving in chunks of any size (down to one byte).

    Examples
    --------
    >>> dec = StreamDecoder()
    >>> frames = dec.feed(chunk)  # doctest: +SKIP
    >>> dec.stats.frames_by_type  # doctest: +SKIP
    {'ANCHOR_FRAME0': 50}
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._base = 0  # stream offset of _buf[0]
        self._scanned = 0  # header pairs starting before this index have been enumerated
        self._pending: list[int] = []  # incomplete candidates, ascending
        self._bytes_in = 0
        self._by_type: dict[str, int] = {}
        self._frames = 0
        self._frame_bytes = 0
        self._skipped = 0
        self._failed = 0
        self._bad_lengths = 0
        self._truncated = 0

    @property
    def stats(self) -> StreamStats:
        """A snapshot of the counters."""
        return StreamStats(
            bytes_in=self._bytes_in,
            frames=self._frames,
            frames_by_type=dict(self._by_type),
            frame_bytes=self._frame_bytes,
            bytes_skipped=self._skipped,
            failed_checks=self._failed,
            bad_lengths=self._bad_lengths,
            truncated_tail_bytes=self._truncated,
            pending_bytes=len(self._buf),
        )

    def feed(self, chunk: bytes | bytearray | memoryview) -> list[Frame]:
        """Add bytes; return the frames completed by them, in stream order."""
        return [f for _, f in self.feed_with_offsets(chunk)]

    def feed_with_offsets(self, chunk: bytes | bytearray | memoryview) -> list[tuple[int, Frame]]:
        """Like :meth:`feed`, with the stream offset (bytes since the first feed) of each frame's header."""
        buf = self._buf
        self._bytes_in += len(chunk)
        buf += chunk
        n = len(buf)
        if n < 2:
            return []
        cands = self._pending + header_candidates(buf, self._scanned)
        self._scanned = n - 1
        pending: list[int] = []
        out: list[tuple[int, Frame]] = []
        consumed = 0
        got = 0
        for p in cands:
            if p < consumed:
                continue
            ftype = _BY_CODE[buf[p] << 8 | buf[p + 1]]
            spec = SPECS[ftype]
            length = spec.fixed_length
            if length is None:
                if p + 4 > n:
                    pending.append(p)
                    continue
                length = buf[p + 2] | buf[p + 3] << 8
                if not spec.min_length <= length <= spec.max_length:
                    self._bad_lengths += 1
                    continue
            end = p + length
            if end > n:
                pending.append(p)
                continue
            if ftype is FrameType.ANCHOR_FRAME0:
                ok = buf[end - 1] == ANCHOR_TAIL
            else:
                ok = sum(buf[p : end - 1]) & 0xFF == buf[end - 1]
            if ok:
                try:
                    frame = FRAME_CLASSES[ftype].decode(buf, p)
                except FrameError:
                    ok = False  # check passed by chance but the blocks contradict the length
            if not ok:
                self._failed += 1
                continue
            out.append((self._base + p, frame))
            self._by_type[ftype.name] = self._by_type.get(ftype.name, 0) + 1
            self._frames += 1
            self._frame_bytes += length
            got += length
            consumed = end
            pending.clear()  # the vendor rule: an accepted frame supersedes earlier incomplete candidates
        cut = pending[0] if pending else max(consumed, n - 1)
        self._skipped += cut - got  # every frame accepted in this call lies before the cut
        del buf[:cut]
        self._base += cut
        self._scanned = max(self._scanned - cut, 0)
        self._pending = [q - cut for q in pending]
        return out

    def flush(self) -> list[Frame]:
        """Declare the end of the input and account for what is left in the buffer.

        Complete frames are always returned by :meth:`feed` already, so the list is empty; the bytes of an
        incomplete frame at the end become ``truncated_tail_bytes`` and any others ``bytes_skipped``.
        The decoder can then be fed a new stream.
        """
        n = len(self._buf)
        start = self._pending[0] if self._pending else n
        self._skipped += start
        self._truncated += n - start
        self._buf.clear()
        self._base += n
        self._scanned = 0
        self._pending = []
        return []


@dataclass(frozen=True, slots=True)
class StreamResult:
    """Frames decoded from a whole byte string, their offsets (n,) and the decoder's final counters."""

    frames: list[Frame]
    offsets: list[int]
    stats: StreamStats


def decode_stream(data: bytes | bytearray | memoryview, chunk_size: int = 0) -> StreamResult:
    """Run a :class:`StreamDecoder` over ``data`` (in ``chunk_size`` pieces if > 0) and flush it."""
    dec = StreamDecoder()
    pairs: list[tuple[int, Frame]] = []
    if chunk_size > 0:
        view = memoryview(data)
        for i in range(0, len(view), chunk_size):
            pairs += dec.feed_with_offsets(view[i : i + chunk_size])
    else:
        pairs = dec.feed_with_offsets(data)
    dec.flush()
    return StreamResult([f for _, f in pairs], [o for o, _ in pairs], dec.stats)
