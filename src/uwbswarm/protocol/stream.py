"""Incremental NLink decoding with byte-level resynchronisation.

:class:`StreamDecoder` follows the resynchronisation scheme of the vendor's generic extractor
(nlink-protocol.md, "How the vendor resynchronises a byte stream"), with its length stall capped and its
output made independent of how the stream is cut into chunks:

1. New bytes are appended to a carry-over buffer; numpy finds every NLink header pair among them.
2. Candidates are walked in stream order; one that starts inside the last accepted frame is skipped.
3. A candidate's length is the type's fixed length, or the uint16 at bytes 2..3, rejected when outside the
   type's bounds (:data:`~uwbswarm.protocol.wire.SPECS`, capped so that a false header with a bogus length
   cannot hold the stream for long).
4. A candidate not yet complete stops the walk until more bytes arrive: every later candidate lies inside its
   span, and deciding one now could accept a false header inside a real frame still arriving (the vendor
   extractor walks on, which makes its output depend on the chunk boundaries). The length caps bound the
   wait a false header can cause; at the end of input (:meth:`StreamDecoder.flush`) the walk goes on past
   what stayed incomplete.
5. A complete candidate is verified (0xEE tail, or the sum) and decoded; one that fails is counted and *not
   consumed*: the walk resumes at the next header candidate, which is the byte-level resync.
6. The buffer keeps bytes from the first undecided candidate, or else only the last byte (half of a header
   pair split across reads).

So feeding a stream in chunks of any size gives the same frames, offsets and counters as feeding it at once,
and the same ANCHOR_FRAME0 frames as :func:`uwbswarm.protocol.bulk.decode_anchor_frames`.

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

# Per header code: type, name, fixed length (0 = variable), length bounds, anchor tail rule; plain values
# because enum attribute access is slow in the per-candidate loop.
_WALK_INFO: dict[int, tuple[FrameType, str, int, int, int, bool]] = {
    t.value: (t, t.name, s.fixed_length or 0, s.min_length, s.max_length, t is FrameType.ANCHOR_FRAME0)
    for t, s in SPECS.items()
}
_DECODERS = {t: cls.decode for t, cls in FRAME_CLASSES.items()}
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
        self._pending: list[int] = []  # undecided candidates (from the first incomplete one), ascending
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
        return self._walk(cands, final=False)

    def flush(self) -> list[Frame]:
        """Declare the end of the input: decide what is left in the buffer, then reset for a new stream.

        Candidates still incomplete are truncated for good, so the walk goes on past them; a short frame that
        lies inside a torn one is returned here. The bytes of the incomplete frame at the end count as
        ``truncated_tail_bytes``, any others as ``bytes_skipped``.
        """
        return [f for _, f in self.flush_with_offsets()]

    def flush_with_offsets(self) -> list[tuple[int, Frame]]:
        """Like :meth:`flush`, with the stream offset of each frame."""
        out = self._walk(self._pending, final=True) if len(self._buf) >= 2 else []
        n = len(self._buf)
        self._skipped += n  # a lone last byte
        self._buf.clear()
        self._base += n
        self._scanned = 0
        self._pending = []
        return out

    def _walk(self, cands: list[int], final: bool) -> list[tuple[int, Frame]]:
        """Decide the candidates in stream order; consume the buffer up to what may still start a frame.

        An incomplete candidate stops the walk (every later candidate lies inside its span, so deciding them
        now could accept a false header inside a real frame still arriving). This keeps the output
        independent of how the stream is cut into chunks; the length caps bound how long a false header can
        hold the walk. With ``final`` (end of input) incomplete candidates are truncated and skipped instead.
        """
        buf = self._buf
        n = len(buf)
        out: list[tuple[int, Frame]] = []
        consumed = 0
        got = 0
        stop = len(cands)
        tail_start = -1  # final walk: first truncated candidate after the last accepted frame
        for i, p in enumerate(cands):
            if p < consumed:
                continue
            ftype, name, fixed, lo_len, hi_len, is_anchor = _WALK_INFO[buf[p] << 8 | buf[p + 1]]
            length = fixed
            if not fixed and p + 4 <= n:
                length = buf[p + 2] | buf[p + 3] << 8
                if not lo_len <= length <= hi_len:
                    self._bad_lengths += 1
                    continue
            if not length or p + length > n:
                if not final:
                    stop = i
                    break
                if tail_start < consumed:
                    tail_start = p
                continue
            end = p + length
            if is_anchor:
                ok = buf[end - 1] == ANCHOR_TAIL
            else:
                ok = sum(buf[p : end - 1]) & 0xFF == buf[end - 1]
            if ok:
                try:
                    frame = _DECODERS[ftype](buf, p)
                except FrameError:
                    ok = False  # the check passed by chance but the blocks contradict the length
            if not ok:
                self._failed += 1
                continue
            out.append((self._base + p, frame))
            self._by_type[name] = self._by_type.get(name, 0) + 1
            self._frames += 1
            self._frame_bytes += length
            got += length
            consumed = end
        pending = [] if final else [q for q in cands[stop:] if q >= consumed]
        if final and tail_start >= consumed:
            # The truncated frame runs to the end of the input: account for it now, keep nothing.
            self._truncated += n - tail_start
            self._skipped += tail_start - got
            del buf[:]
            self._base += n
            self._scanned = 0
            return out
        cut = pending[0] if pending else max(consumed, n - 1)
        self._skipped += cut - got  # every frame accepted in this walk lies before the cut
        del buf[:cut]
        self._base += cut
        self._scanned = max(self._scanned - cut, 0)
        self._pending = [q - cut for q in pending]
        return out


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
    pairs += dec.flush_with_offsets()
    return StreamResult([f for _, f in pairs], [o for o, _ in pairs], dec.stats)
