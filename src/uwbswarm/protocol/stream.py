"""Incremental NLink decoding with byte-level resynchronisation.

:class:`StreamDecoder` follows the resynchronisation scheme of the vendor's generic extractor
(nlink-protocol.md, "How the vendor resynchronises a byte stream"), with its length stall capped, its output
made independent of how the stream is cut into chunks, and two rules of its own against false headers:

1. New bytes are appended to a carry-over buffer; numpy finds every header pair among them (LinkTrack
   frames, and the frames of other Nooploop products of :mod:`uwbswarm.protocol.foreign`).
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
6. **Chained or confirmed.** A verified candidate that starts where the last accepted frame ended (or at the
   start of the stream) is accepted at once, unless a header inside it starts a frame that verifies, or
   one running past its end while no frame follows it (a torn frame whose sum passed by chance); then it
   is judged as below, which may wait one frame period. An ANCHOR_FRAME0 that agrees with the frame
   before it in every plausibility check of rule 8 is accepted at once whatever it holds: those checks read
   the trailer a tear would fill with the next frame's bytes. A candidate that starts after skipped bytes
   may be a false header inside garbage whose 8-bit sum passed by chance (1 in 256) and whose span would
   swallow the real frames after it. It is accepted when the frame at its end also verifies (unless verified
   frames back to back from a header inside it end on that same boundary: they explain its bytes as more
   frames), or when it ends the input; otherwise, if a header inside its span starts a frame that
   verifies and is itself followed by a verified frame, the candidate is given up (counted as
   ``displaced``) in favour of that frame; failing both, it is accepted. Deciding this waits for the bytes
   it needs, so it only delays the first frame after garbage and the rare frame with a header inside.
7. A verified frame of another product is consumed and counted as known-but-unsupported.
8. ANCHOR_FRAME0, which has no checksum, goes through the plausibility checks of
   :mod:`uwbswarm.protocol.plausibility` (range, valid-block pattern, node, local time, jumps); a frame held
   there for confirmation holds the frames after it, so the output stays in stream order.
9. The buffer keeps bytes from the first undecided candidate, or else only the last byte (half of a header
   pair split across reads).

So feeding a stream in chunks of any size gives the same frames, offsets and counters as feeding it at once,
and, with the plausibility checks off (``checks=None``) and no false header in the capture, the same
ANCHOR_FRAME0 frames as :func:`uwbswarm.protocol.bulk.decode_anchor_frames`.

The decoder never raises on input bytes and never returns a frame that fails its check. Its counters satisfy
``bytes_in == frame_bytes + bytes_skipped + truncated_tail_bytes + pending_bytes`` at every moment (the bytes
of other products' frames and of rejected ANCHOR_FRAME0 frames are among the skipped ones).
"""

from __future__ import annotations

from bisect import bisect_left
from dataclasses import dataclass, field

import numpy as np

from uwbswarm.errors import FrameError
from uwbswarm.protocol.foreign import FOREIGN_SPECS, ForeignSpec, foreign_length
from uwbswarm.protocol.frames import FRAME_CLASSES, Frame
from uwbswarm.protocol.linktrack import AnchorFrame0
from uwbswarm.protocol.plausibility import AnchorChecks, AnchorScreen, Fate
from uwbswarm.protocol.wire import ANCHOR_TAIL, SPECS, FrameType

__all__ = ["StreamDecoder", "StreamResult", "StreamStats", "decode_stream", "header_candidates"]

# Per header code: type (None for another product's frame), name, fixed length (0 = variable), length
# bounds, anchor tail rule, foreign spec; plain values because enum attribute access is slow in the
# per-candidate loop.
_WalkInfo = tuple[FrameType | None, str, int, int, int, bool, ForeignSpec | None]
_WALK_INFO: dict[int, _WalkInfo] = {
    t.value: (t, t.name, s.fixed_length or 0, s.min_length, s.max_length, t is FrameType.ANCHOR_FRAME0, None)
    for t, s in SPECS.items()
}
_WALK_INFO.update(
    {
        c: (None, s.name, s.fixed_length or 0, s.min_length, s.max_length, False, s)
        for c, s in FOREIGN_SPECS.items()
    }
)
_DECODERS = {t: cls.decode for t, cls in FRAME_CLASSES.items()}
_NAME_OF: dict[type, str] = {cls: t.name for t, cls in FRAME_CLASSES.items()}
_DEFAULT_CHECKS = AnchorChecks()
# Header pairs as little-endian uint16 codes (first byte low): a lookup table makes the scan one numpy pass.
_PAIR_LUT = np.zeros(1 << 16, dtype=bool)
_FIRST_LUT = np.zeros(256, dtype=bool)
for _code in _WALK_INFO:
    _PAIR_LUT[(_code >> 8) | (_code & 0xFF) << 8] = True
    _FIRST_LUT[_code >> 8] = True

# Outcomes of judging one candidate.
_OK, _BAD_LENGTH, _INCOMPLETE, _BAD_CHECK, _NO_HEADER = range(5)
# Decisions on a verified candidate that does not follow the last accepted frame.
_ACCEPT, _WAIT, _DISPLACE = range(3)
_Judged = tuple[int, int, Frame | None]


def header_candidates(data: bytes | bytearray | memoryview, start: int = 0) -> list[int]:
    """Offsets ``p >= start`` where ``data[p], data[p+1]`` is a known header pair, ascending.

    Known pairs are the LinkTrack frames' and those of :data:`~uwbswarm.protocol.foreign.FOREIGN_SPECS`.
    """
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
        Bytes not returned as part of a frame: garbage, corrupted frames, other products' frames and
        ANCHOR_FRAME0 frames rejected by the plausibility checks.
    failed_checks : int
        Complete candidates that failed their check (tail or sum) or whose blocks contradict the length.
    bad_lengths : int
        Candidates whose length field was outside the type's bounds.
    truncated_tail_bytes : int
        Bytes of an incomplete frame left at :meth:`StreamDecoder.flush`.
    pending_bytes : int
        Bytes held waiting for more input (the buffer, and frames waiting behind an ANCHOR_FRAME0 held for
        confirmation).
    unsupported_by_type : dict of str to int
        Verified frames of other Nooploop products (TOFSense, TOFSense-M, IOT), known but not decoded, by
        frame name.
    unsupported_bytes : int
        Bytes of those frames (part of ``bytes_skipped``).
    implausible : dict of str to int
        ANCHOR_FRAME0 frames that passed their tail check but were rejected by a plausibility check, by
        check name (:data:`~uwbswarm.protocol.plausibility.CHECK_NAMES`).
    displaced : int
        Verified candidates after skipped bytes given up for a later frame inside their span (rule 6).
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
    unsupported_by_type: dict[str, int] = field(default_factory=dict)
    unsupported_bytes: int = 0
    implausible: dict[str, int] = field(default_factory=dict)
    displaced: int = 0

    @property
    def unsupported_frames(self) -> int:
        """Frames of other products, all types."""
        return sum(self.unsupported_by_type.values())

    @property
    def implausible_frames(self) -> int:
        """ANCHOR_FRAME0 frames rejected by the plausibility checks, all checks."""
        return sum(self.implausible.values())

    def anomalies(self) -> str:
        """One line of what a summary should name beyond skipped bytes: other products' frames, implausible
        ANCHOR_FRAME0 frames by check, displaced false frames; '' when there were none."""
        parts = []
        if self.unsupported_by_type:
            other = ", ".join(f"{k} {v}" for k, v in sorted(self.unsupported_by_type.items()))
            parts.append(f"other products' frames {other}")
        if self.implausible:
            checks = ", ".join(f"{k} {v}" for k, v in sorted(self.implausible.items()))
            parts.append(f"implausible ANCHOR_FRAME0 rejected ({checks})")
        if self.displaced:
            parts.append(f"false frames displaced {self.displaced}")
        return "; ".join(parts)


class StreamDecoder:
    """Decode NLink frames from bytes arriving in chunks of any size (down to one byte).

    Parameters
    ----------
    checks : AnchorChecks or None
        Limits of the ANCHOR_FRAME0 plausibility checks (default limits when omitted); None turns the
        checks off.

    Examples
    --------
    >>> dec = StreamDecoder()
    >>> frames = dec.feed(chunk)  # doctest: +SKIP
    >>> dec.stats.frames_by_type  # doctest: +SKIP
    {'ANCHOR_FRAME0': 50}
    """

    def __init__(self, checks: AnchorChecks | None = _DEFAULT_CHECKS) -> None:
        self._buf = bytearray()
        self._base = 0  # stream offset of _buf[0]
        self._scanned = 0  # header pairs starting before this index have been enumerated
        self._pending: list[int] = []  # undecided candidates (from the first incomplete one), ascending
        self._chain = 0  # stream offset where a frame follows the last accepted one (rule 6)
        self._screen = AnchorScreen(checks) if checks is not None else None
        self._queue: list[tuple[int, Frame, int]] = []  # a held ANCHOR_FRAME0 and the frames behind it
        self._queued = 0
        self._bytes_in = 0
        self._by_type: dict[str, int] = {}
        self._frames = 0
        self._frame_bytes = 0
        self._skipped = 0
        self._failed = 0
        self._bad_lengths = 0
        self._truncated = 0
        self._foreign: dict[str, int] = {}
        self._foreign_bytes = 0
        self._displaced = 0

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
            pending_bytes=len(self._buf) + self._queued,
            unsupported_by_type=dict(self._foreign),
            unsupported_bytes=self._foreign_bytes,
            implausible=dict(self._screen.rejected) if self._screen is not None else {},
            displaced=self._displaced,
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
        ``truncated_tail_bytes``, any others as ``bytes_skipped``. An ANCHOR_FRAME0 still held for
        confirmation is rejected, and the frames behind it are returned.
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
        self._chain = self._base
        if self._screen is not None and self._screen.finish():
            self._release(out, keep_held=False)
        return out

    # --- the walk ---------------------------------------------------------------------------------

    def _judge(self, p: int, final: bool) -> _Judged:
        """Status, length and decoded frame (None for another product's) of the candidate at ``p``."""
        buf = self._buf
        n = len(buf)
        if p + 1 >= n:  # one byte left: it may still become a header pair
            return (_INCOMPLETE if p < n and not final and _FIRST_LUT[buf[p]] else _NO_HEADER), 0, None
        info = _WALK_INFO.get(buf[p] << 8 | buf[p + 1])
        if info is None:
            return _NO_HEADER, 0, None
        ftype, _, fixed, lo_len, hi_len, is_anchor, foreign = info
        if foreign is not None:
            length = foreign_length(buf, p, foreign)
            if length < 0:
                return _BAD_LENGTH, 0, None
        else:
            length = fixed
            if not fixed and p + 4 <= n:
                length = buf[p + 2] | buf[p + 3] << 8
                if not lo_len <= length <= hi_len:
                    return _BAD_LENGTH, 0, None
        if not length or p + length > n:
            return _INCOMPLETE, length, None
        end = p + length
        if is_anchor:
            ok = buf[end - 1] == ANCHOR_TAIL
        else:
            ok = sum(buf[p : end - 1]) & 0xFF == buf[end - 1]
        if not ok:
            return _BAD_CHECK, length, None
        if ftype is None:
            return _OK, length, None
        try:
            return _OK, length, _DECODERS[ftype](buf, p)
        except FrameError:
            return _BAD_CHECK, length, None  # the check passed by chance but the blocks contradict the length

    def _followed(self, e: int, final: bool, memo: dict[int, _Judged]) -> int:
        """Whether a verified frame starts at ``e`` (the end of another): _OK, _INCOMPLETE or _NO_HEADER."""
        if e >= len(self._buf):
            return _OK if final else _INCOMPLETE  # a frame that ends the input is followed by nothing
        got = memo.get(e)
        if got is None:
            got = memo[e] = self._judge(e, final)
        status = got[0]
        if status == _INCOMPLETE and final:
            return _NO_HEADER
        return status if status in (_OK, _INCOMPLETE) else _NO_HEADER

    def _unchained(self, i: int, cands: list[int], length: int, final: bool, memo: dict[int, _Judged]) -> int:
        """Rule 6 for the verified candidate ``cands[i]`` that does not follow the last accepted frame."""
        p = cands[i]
        end = p + length
        after = self._followed(end, final, memo)
        if after == _INCOMPLETE:
            return _WAIT
        if after == _OK:
            return self._refined(i, cands, end, final, memo)
        for q in cands[i + 1 : bisect_left(cands, end, i + 1)]:
            got = memo.get(q)
            if got is None:
                got = memo[q] = self._judge(q, final)
            status, q_len, _ = got
            if status == _INCOMPLETE and not final:
                return _WAIT
            if status != _OK:
                continue
            after = self._followed(q + q_len, final, memo)
            if after == _INCOMPLETE:
                return _WAIT
            if after == _OK:
                return _DISPLACE
        return _ACCEPT

    def _refined(self, i: int, cands: list[int], end: int, final: bool, memo: dict[int, _Judged]) -> int:
        """_DISPLACE when verified frames back to back from a header inside ``cands[i]`` end exactly at its
        ``end``: they explain the same bytes as more frames (a false header that happens to end on a real
        frame boundary), else _ACCEPT. Every byte up to ``end`` is there, so this never waits."""
        for q in cands[i + 1 : bisect_left(cands, end, i + 1)]:
            pos = q
            while pos < end:
                got = memo.get(pos)
                if got is None:
                    got = memo[pos] = self._judge(pos, final)
                if got[0] != _OK:
                    break
                pos += got[1]
            if pos == end:
                return _DISPLACE
        return _ACCEPT

    def _chained(
        self,
        i: int,
        cands: list[int],
        length: int,
        final: bool,
        memo: dict[int, _Judged],
        frame: Frame | None,
    ) -> int:
        """Rule 6 for a verified candidate that follows the last accepted frame but has headers inside it.

        A torn frame (cut short, the next frame's bytes after its head) can pass its 8-bit sum by chance
        and would swallow the next frame. So when a header inside it starts a frame that verifies, or
        starts one running past its end while no frame follows it, the candidate must pass the test of a
        candidate after skipped bytes. Header pairs inside that start no valid frame (the usual case: a
        pair by chance in the payload) cost nothing when the next frame follows.

        An ANCHOR_FRAME0 that agrees with the frame before it in every plausibility check (rule 8) is not
        held for a header running past its end while that frame is incomplete, and a frame that verifies
        wholly inside it does not count: a torn one would carry the next frame's bytes in its trailer, where
        the node id and the local clock must match the stream's, so those checks stand in for the next
        frame's confirmation. So a live stream does not wait a frame period on a header pair running past
        the frame's end (a 0x55 0x00 pair among its zero-filled bytes: more than half the frames of a 30-tag
        stream), and a short frame of another product that verifies by chance inside the frame (a 0x57 0x00
        pair whose 8-bit sum passed, once in 1,500 frames of that stream) cannot displace it. A frame that
        verifies from inside it past its end is the next frame come early (a tear of the last few bytes,
        whose trailer the checks barely see) and is tested as ever.
        """
        end = cands[i] + length
        agrees = isinstance(frame, AnchorFrame0) and self._screen is not None and self._screen.agrees(frame)
        beyond = False
        for q in cands[i + 1 : bisect_left(cands, end, i + 1)]:
            got = memo.get(q)
            if got is None:
                got = memo[q] = self._judge(q, final)
            if got[0] == _OK and not (agrees and q + got[1] <= end):
                return self._unchained(i, cands, length, final, memo)
            beyond = beyond or got[0] == _INCOMPLETE
        if not beyond or agrees:
            return _ACCEPT
        after = self._followed(end, final, memo)
        if after == _OK:
            return _ACCEPT
        return _WAIT if after == _INCOMPLETE else self._unchained(i, cands, length, final, memo)

    def _walk(self, cands: list[int], final: bool) -> list[tuple[int, Frame]]:
        """Decide the candidates in stream order; consume the buffer up to what may still start a frame.

        An incomplete candidate stops the walk (every later candidate lies inside its span, so deciding them
        now could accept a false header inside a real frame still arriving), and so does a candidate after
        skipped bytes whose confirmation (rule 6) needs bytes not yet there. This keeps the output
        independent of how the stream is cut into chunks; the length caps bound how long a false header can
        hold the walk. With ``final`` (end of input) incomplete candidates are truncated and skipped instead.
        """
        buf = self._buf
        n = len(buf)
        out: list[tuple[int, Frame]] = []
        memo: dict[int, _Judged] = {}
        consumed = 0
        got = 0
        chain = self._chain - self._base
        stop = len(cands)
        tail_start = -1  # final walk: first truncated candidate after the last accepted frame
        for i, p in enumerate(cands):
            if p < consumed:
                continue
            judged = memo.get(p)
            if judged is None:
                judged = self._judge(p, final)
            status, length, frame = judged
            if status == _BAD_LENGTH:
                self._bad_lengths += 1
                continue
            if status == _INCOMPLETE:
                if not final:
                    stop = i
                    break
                if tail_start < consumed:
                    tail_start = p
                continue
            if status != _OK:
                self._failed += 1
                continue
            screen = self._screen
            if screen is not None and isinstance(frame, AnchorFrame0) and screen.reject_alone(frame):
                continue  # wrong in itself (rule 8): not consumed, so a real frame inside it still decodes
            decision = _ACCEPT
            if p != chain:
                decision = self._unchained(i, cands, length, final, memo)
            elif i + 1 < len(cands) and cands[i + 1] < p + length:
                decision = self._chained(i, cands, length, final, memo, frame)
            if decision != _ACCEPT:
                if decision == _WAIT:
                    stop = i
                    break
                self._displaced += 1
                continue
            end = p + length
            got += length
            consumed = chain = end
            if frame is None:
                name = _WALK_INFO[buf[p] << 8 | buf[p + 1]][1]
                self._foreign[name] = self._foreign.get(name, 0) + 1
                self._foreign_bytes += length
                self._skipped += length
            else:
                self._accept(self._base + p, frame, length, out)
        self._chain = self._base + chain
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

    # --- the plausibility gate --------------------------------------------------------------------

    def _accept(self, offset: int, frame: Frame, length: int, out: list[tuple[int, Frame]]) -> None:
        """Pass a verified frame through the ANCHOR_FRAME0 checks, keeping the output in stream order."""
        screen = self._screen
        if screen is None or not isinstance(frame, AnchorFrame0):
            if self._queue:
                self._queue.append((offset, frame, length))
                self._queued += length
            else:
                self._emit(offset, frame, length, out)
            return
        held, this = screen.judge(frame)
        if held is not Fate.NONE:
            self._release(out, keep_held=held is Fate.EMIT)
        if this is Fate.EMIT:  # nothing is held any more
            self._emit(offset, frame, length, out)
        else:
            self._queue = [(offset, frame, length)]
            self._queued = length

    def _release(self, out: list[tuple[int, Frame]], keep_held: bool) -> None:
        """Settle the held ANCHOR_FRAME0 (emit or drop it) and emit the frames that waited behind it."""
        queue, self._queue, self._queued = self._queue, [], 0
        for k, (offset, frame, length) in enumerate(queue):
            if k == 0 and not keep_held:
                self._skipped += length
            else:
                self._emit(offset, frame, length, out)

    def _emit(self, offset: int, frame: Frame, length: int, out: list[tuple[int, Frame]]) -> None:
        out.append((offset, frame))
        name = _NAME_OF[type(frame)]
        self._by_type[name] = self._by_type.get(name, 0) + 1
        self._frames += 1
        self._frame_bytes += length


@dataclass(frozen=True, slots=True)
class StreamResult:
    """Frames decoded from a whole byte string, their offsets (n,) and the decoder's final counters."""

    frames: list[Frame]
    offsets: list[int]
    stats: StreamStats


def decode_stream(
    data: bytes | bytearray | memoryview, chunk_size: int = 0, checks: AnchorChecks | None = _DEFAULT_CHECKS
) -> StreamResult:
    """Run a :class:`StreamDecoder` with ``checks`` over ``data`` (``chunk_size`` pieces if > 0); flush it."""
    dec = StreamDecoder(checks)
    pairs: list[tuple[int, Frame]] = []
    if chunk_size > 0:
        view = memoryview(data)
        for i in range(0, len(view), chunk_size):
            pairs += dec.feed_with_offsets(view[i : i + chunk_size])
    else:
        pairs = dec.feed_with_offsets(data)
    pairs += dec.flush_with_offsets()
    return StreamResult([f for _, f in pairs], [o for o, _ in pairs], dec.stats)
