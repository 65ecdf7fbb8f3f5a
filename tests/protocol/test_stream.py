"""StreamDecoder: chunking, resync after garbage and bad checks, bogus lengths, counters, and fuzzing."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from protocol_samples import synthetic_frames, vector_bytes

from uwbswarm.protocol import AnchorFrame0, Frame, NodeFrame3, StreamDecoder, decode_frame, decode_stream
from uwbswarm.protocol.plausibility import AnchorChecks
from uwbswarm.protocol.stream import StreamStats
from uwbswarm.protocol.wire import SPECS, FrameType

POOL = synthetic_frames()
FUZZ = settings(deadline=None, max_examples=100, suppress_health_check=[HealthCheck.too_slow])


def _frame_len(raw: bytes) -> int:
    return len(raw)


def _balanced(s: StreamStats) -> bool:
    return s.bytes_in == s.frame_bytes + s.bytes_skipped + s.truncated_tail_bytes + s.pending_bytes


def _feed_all(
    data: bytes, sizes: list[int], checks: AnchorChecks | None = None
) -> tuple[list[tuple[int, Frame]], StreamDecoder]:
    """Feed ``data`` in chunks of ``sizes`` (cycled); the pool's frames have no continuity, so by default
    the ANCHOR_FRAME0 plausibility checks are off."""
    dec = StreamDecoder(checks)
    out: list[tuple[int, Frame]] = []
    pos = 0
    i = 0
    while pos < len(data):
        n = sizes[i % len(sizes)] if sizes else len(data)
        out += dec.feed_with_offsets(data[pos : pos + n])
        assert _balanced(dec.stats)
        pos += n
        i += 1
    out += dec.flush_with_offsets()
    assert _balanced(dec.stats)
    return out, dec


def test_every_type_in_one_chunk_and_in_one_byte_chunks() -> None:
    data = b"".join(POOL)
    offsets = np.cumsum([0] + [len(r) for r in POOL[:-1]]).tolist()
    whole = decode_stream(data)
    assert whole.offsets == offsets
    assert [f.encode() for f in whole.frames] == POOL
    assert whole.stats.bytes_skipped == 0 and whole.stats.failed_checks == 0
    assert sum(whole.stats.frames_by_type.values()) == len(POOL)
    assert whole.stats.frames_by_type["ANCHOR_FRAME0"] == 2
    one, _ = _feed_all(data, [1])
    assert [o for o, _ in one] == offsets
    assert [f for _, f in one] == whole.frames


def test_frames_split_at_every_position() -> None:
    data = POOL[0] + POOL[5] + POOL[4]
    expected = decode_stream(data).frames
    assert len(expected) == 3
    for cut in range(1, len(data)):
        dec = StreamDecoder()
        got = dec.feed(data[:cut]) + dec.feed(data[cut:])
        assert got == expected, cut


def test_garbage_between_frames_is_skipped_and_counted() -> None:
    junk = b"\x00\x55\x12\xff"  # includes a lone header byte
    data = junk + POOL[5] + b"abc" + POOL[0] + junk
    res = decode_stream(data)
    assert [f.encode() for f in res.frames] == [POOL[5], POOL[0]]
    assert res.stats.bytes_skipped == 2 * len(junk) + 3
    assert res.stats.truncated_tail_bytes == 0


def test_corrupted_check_is_counted_then_the_next_frame_decodes() -> None:
    """The third-party parser's scenario: fragments, 3 garbage bytes, a bad checksum, then a good frame."""
    good = POOL[5]
    bad = good[:-1] + bytes(((good[-1] + 1) & 0xFF,))
    stream = good + b"\x01\x02\x03" + bad + good + good
    dec = StreamDecoder()
    frames = dec.feed(stream[:10]) + dec.feed(stream[10:50]) + dec.feed(stream[50:])
    assert [f.encode() for f in frames] == [good, good, good]
    assert dec.stats.failed_checks == 1
    assert dec.stats.bytes_skipped == 3 + len(bad)


def test_bad_anchor_tail_then_good_frames() -> None:
    good = POOL[0]
    bad = good[:-1] + b"\x00"
    res = decode_stream(bad + good, chunk_size=100)
    assert [f.encode() for f in res.frames] == [good]
    assert res.stats.failed_checks == 1


def test_bogus_huge_length_in_a_payload_does_not_stall() -> None:
    trap = b"\x55\x02\xff\xff"  # NODE_FRAME0 header claiming 65535 bytes
    dec = StreamDecoder()
    assert dec.feed(trap) == []
    # The first frame after skipped bytes waits for the frame after it (the resync rule).
    assert dec.feed(POOL[5]) == []
    got = dec.feed(POOL[4])
    assert [f.encode() for f in got] == [POOL[5], POOL[4]]
    assert dec.stats.bad_lengths == 1


def test_false_header_with_the_longest_allowed_length_holds_frames_only_up_to_its_cap() -> None:
    cap = SPECS[FrameType.NODE_FRAME0].max_length
    trap = b"\x55\x02" + cap.to_bytes(2, "little")
    frames = [POOL[5], POOL[4]] * 60  # about 10 kB, more than the cap
    dec = StreamDecoder()
    dec.feed(trap)
    got = []
    arrived = len(trap)
    for raw in frames:
        got += dec.feed(raw)
        arrived += len(raw)
        assert dec.stats.pending_bytes <= cap  # never more held than the cap
        if arrived >= cap:
            assert got, "frames still held after the false header's capped length arrived"
    assert [f.encode() for f in got + dec.flush()] == frames
    assert dec.stats.failed_checks == 1 and dec.stats.bytes_skipped == len(trap)


def test_short_frame_inside_a_torn_frame_at_the_end_comes_out_at_flush() -> None:
    torn = POOL[0][:200]  # an ANCHOR_FRAME0 cut short by the end of the capture
    dec = StreamDecoder()
    assert dec.feed(torn + POOL[5]) == []  # held: POOL[5] lies inside the torn frame's span
    assert [f.encode() for f in dec.flush()] == [POOL[5]]
    assert dec.stats.truncated_tail_bytes == 0 and dec.stats.bytes_skipped == 200


def test_incomplete_frame_at_the_end_is_the_truncated_tail() -> None:
    res = decode_stream(POOL[5] + POOL[0][:300], chunk_size=64)
    assert len(res.frames) == 1
    assert res.stats.truncated_tail_bytes == 300
    assert res.stats.pending_bytes == 0


@FUZZ
@given(case=st.data())
def test_output_does_not_depend_on_the_chunking(case: st.DataObject) -> None:
    data, _, _ = case.draw(_damaged_stream())
    sizes = case.draw(st.lists(st.integers(1, 1200), min_size=1, max_size=6))
    whole = decode_stream(data)
    pairs, dec = _feed_all(data, sizes, AnchorChecks())
    assert [o for o, _ in pairs] == whole.offsets
    assert [f for _, f in pairs] == whole.frames
    assert dec.stats == whole.stats


def test_decoder_is_reusable_after_flush() -> None:
    dec = StreamDecoder()
    dec.feed(POOL[0][:100])
    assert dec.flush() == []
    assert [f.encode() for f in dec.feed(POOL[5])] == [POOL[5]]


def test_golden_raw_stream_offsets(vectors_by_id: dict[str, dict[str, Any]]) -> None:
    vector = vectors_by_id["zhang2025_rawstream_Indoor_Range_error_Indoor_NLOS_CH5_7_data_hex10"]
    data = vector_bytes(vector)
    for chunk in (0, 1, 7, 4096):
        res = decode_stream(data, chunk_size=chunk)
        assert res.offsets == vector["expected"]["frame_offsets"]
        assert res.stats.bytes_skipped == 512 and res.stats.truncated_tail_bytes == 3500 - 512 - 3 * 896


def _verified(data: bytes, pairs: list[tuple[int, Frame]]) -> None:
    """Every frame is decodable from the input at its offset and re-encodes to those exact bytes."""
    end = 0
    for off, frame in pairs:
        raw = frame.encode()
        assert off >= end, "frames overlap"
        assert data[off : off + len(raw)] == raw
        assert decode_frame(data, off) == frame
        end = off + len(raw)


@FUZZ
@given(data=st.binary(max_size=3000), sizes=st.lists(st.integers(1, 700), min_size=1, max_size=8))
def test_random_bytes_never_raise_and_never_yield_bad_frames(data: bytes, sizes: list[int]) -> None:
    pairs, _ = _feed_all(data, sizes)
    _verified(data, pairs)


# Header-rich noise: many candidate headers, lengths and tails, so the check paths are exercised.
_NOISE = st.lists(
    st.sampled_from([b"\x55", b"\x54", b"\x52", b"\x00", b"\x05", b"\xee", b"\xff", b"\x16\x00", b"\xfa"]),
    max_size=400,
).map(b"".join)


@FUZZ
@given(
    data=st.lists(st.one_of(_NOISE, st.sampled_from(POOL)), max_size=12).map(b"".join),
    sizes=st.lists(st.integers(1, 300), min_size=1, max_size=5),
)
def test_header_rich_noise_never_yields_bad_frames(data: bytes, sizes: list[int]) -> None:
    pairs, _ = _feed_all(data, sizes)
    _verified(data, pairs)


@st.composite
def _damaged_stream(draw: st.DrawFn) -> tuple[bytes, list[int], list[int]]:
    """Frames from the pool, some corrupted (byte flip), cut short, lengthened or split by garbage."""
    picks = draw(st.lists(st.integers(0, len(POOL) - 1), min_size=1, max_size=10))
    out = b""
    intact: list[int] = []
    for i in picks:
        raw = POOL[i]
        op = draw(st.sampled_from(["keep", "keep", "flip", "delete", "insert", "garbage"]))
        if op == "keep":
            intact.append(len(out))
        elif op == "flip":
            k = draw(st.integers(0, len(raw) - 1))
            raw = raw[:k] + bytes((raw[k] ^ draw(st.integers(1, 255)),)) + raw[k + 1 :]
        elif op == "delete":
            k = draw(st.integers(0, len(raw) - 1))
            raw = raw[:k] + raw[k + draw(st.integers(1, 20)) :]
        elif op == "insert":
            k = draw(st.integers(0, len(raw)))
            raw = raw[:k] + draw(st.binary(min_size=1, max_size=20)) + raw[k:]
        else:
            out += draw(st.binary(max_size=30))
            intact.append(len(out))
        out += raw
    sizes = draw(st.lists(st.integers(1, 1000), min_size=1, max_size=4))
    return out, intact, sizes


@settings(deadline=None, max_examples=80, suppress_health_check=[HealthCheck.too_slow])
@given(case=_damaged_stream())
def test_damaged_streams_recover_the_untouched_frames(case: tuple[bytes, list[int], list[int]]) -> None:
    """Each untouched frame comes out, unless a frame that passed its check started earlier and covers it."""
    data, intact, sizes = case
    pairs, _ = _feed_all(data, sizes)
    _verified(data, pairs)
    found = {off for off, _ in pairs}
    spans = [(off, off + len(f.encode())) for off, f in pairs]
    for off in intact:
        if off in found:
            continue
        assert any(s < off < e for s, e in spans), f"untouched frame at {off} lost without a covering frame"


def test_a_flipped_check_byte_loses_only_that_frame() -> None:
    rng = np.random.default_rng(3)
    frames = [
        NodeFrame3.from_ranges(i % 4, [0, 1, 2], rng.uniform(1, 20, 3), i, i).encode() for i in range(40)
    ]
    frames += [
        AnchorFrame0.from_ranges(rng.uniform(1, 20, (2, 8)), local_time_ms=i).encode() for i in range(10)
    ]
    order = rng.permutation(len(frames))
    damaged = set(rng.choice(len(frames), size=8, replace=False).tolist())
    data = b""
    for j in order:
        raw = frames[j]
        data += raw[:-1] + bytes((raw[-1] ^ 0x5A,)) if j in damaged else raw
    res = decode_stream(data, chunk_size=4096, checks=None)  # shuffled anchor frames: no continuity
    assert len(res.frames) == len(frames) - len(damaged)
    assert res.stats.failed_checks >= len(damaged)


@pytest.mark.parametrize("chunk", [1, 3, 896, 4096])
def test_counters_stay_balanced(chunk: int) -> None:
    data = b"zz" + b"".join(POOL) + POOL[0][:10]
    res = decode_stream(data, chunk_size=chunk)
    s = res.stats
    assert s.bytes_in == len(data)
    assert s.frame_bytes == sum(_frame_len(r) for r in POOL)
    assert s.bytes_skipped == 2 and s.truncated_tail_bytes == 10 and s.pending_bytes == 0
