"""Resynchronisation: a false header inside garbage whose sum passes does not swallow the real frames."""

from __future__ import annotations

import dataclasses

import numpy as np
from protocol_samples import anchor_flight

from uwbswarm.device.scene import MovingScene
from uwbswarm.device.sources import SceneSource
from uwbswarm.protocol import AnchorFrame0, NodeFrame3, StreamDecoder, decode_stream
from uwbswarm.protocol.wire import check_sum

NODE = [
    NodeFrame3.from_ranges(1, [0, 1, 2], [2.5 + i / 100, 3.5, 4.25], 20 * i, 20 * i).encode()
    for i in range(8)
]


def _false_tag_frame(garbage_before: bytes, following: bytes) -> bytes:
    """Garbage holding a TAG_FRAME0 header (128 bytes, sum check) whose sum passes on the bytes after it.

    The false frame spans the garbage and the first 128 - len(garbage) bytes of ``following``; one filler
    byte is chosen so that its byte 127 (a byte of a real frame) is the sum of the 127 before it.
    """
    head = garbage_before + b"\x55\x01"
    span = 128 - 2 - 1  # bytes of the false frame after its header pair, before its check byte
    filler = bytearray(20)
    inside = bytes(filler) + following
    target = inside[span]
    filler[0] = (target - check_sum(b"\x55\x01" + inside[1:span])) & 0xFF
    return head + bytes(filler)


def test_a_false_header_in_garbage_gives_way_to_the_real_frames_inside_it() -> None:
    tail = b"".join(NODE[1:])
    garbage = _false_tag_frame(b"zz", tail)
    data = NODE[0] + garbage + tail
    # Without the rule the false TAG_FRAME0 would pass and cover the first 4 real frames after it.
    assert sum(data[len(NODE[0]) + 2 : len(NODE[0]) + 2 + 127]) & 0xFF == data[len(NODE[0]) + 2 + 127]
    for chunk in (0, 1, 29, 100):
        res = decode_stream(data, chunk_size=chunk)
        assert [f.encode() for f in res.frames] == NODE, chunk
        assert res.stats.displaced == 1 and res.stats.frames_by_type == {"NODE_FRAME3": 8}


def test_the_first_frame_after_garbage_waits_for_the_next_one() -> None:
    dec = StreamDecoder()
    assert dec.feed(b"\x00\x13" + NODE[0]) == []
    assert [f.encode() for f in dec.feed(NODE[1])] == NODE[:2]
    assert [f.encode() for f in dec.feed(NODE[2])] == NODE[2:3]  # chained: at once
    assert dec.feed(b"\x77" + NODE[3]) == []
    assert [f.encode() for f in dec.flush()] == NODE[3:4]  # ends the input: accepted


def _header_rich_garbage(rng: np.random.Generator, size: int) -> bytes:
    """Random bytes with NLink header pairs planted every few bytes (the worst case for resync)."""
    out = bytearray(rng.integers(0, 256, size, dtype=np.uint8).tobytes())
    heads = [
        b"\x55\x00",
        b"\x55\x01",
        b"\x55\x04",
        b"\x55\x05",
        b"\x54\x00",
        b"\x52\x00",
        b"\x57\x00",
        b"\x6a\x00",
    ]
    for p in rng.integers(0, max(size - 2, 1), size // 6):
        out[p : p + 2] = heads[int(rng.integers(len(heads)))]
    return bytes(out[:size])


def test_real_frames_after_a_corrupted_stretch_are_not_lost() -> None:
    """Seeded: 300 streams of clean frames, a burst of header-rich garbage, then 12 clean frames each."""
    rng = np.random.default_rng(11)
    after = lost = 0
    for case in range(300):
        if case % 2:
            frames = [f.encode() for f in anchor_flight(16, seed=case)]
        else:
            frames = [
                NodeFrame3.from_ranges(2, [0, 1, 2, 3], rng.uniform(1, 30, 4), 20 * i, 20 * i).encode()
                for i in range(16)
            ]
        burst = _header_rich_garbage(rng, int(rng.integers(1, 3000)))
        data = b"".join(frames[:4]) + burst + b"".join(frames[4:])
        start = len(b"".join(frames[:4])) + len(burst)
        want = {start + sum(len(f) for f in frames[4:k]): frames[k] for k in range(4, 16)}
        res = decode_stream(data, chunk_size=int(rng.integers(1, 2000)))
        got = {o: f.encode() for o, f in zip(res.offsets, res.frames, strict=True)}
        after += len(want)
        lost += sum(got.get(o) != raw for o, raw in want.items())
    assert after == 3600 and lost == 0


def test_anchor_frames_fed_one_by_one_come_out_at_once() -> None:
    """A live 30-tag ANCHOR_FRAME0 stream (the emulator's): each frame is emitted when its last byte arrives,
    not one frame period later, although most hold a header pair that runs past their end (0x55 0x00 among
    zero bytes)."""
    scene = MovingScene(n_tags=30)
    source = SceneSource(scene, np.random.default_rng(1), rate_hz=50.0)
    frames = [source.frame_at(i / 50.0).data for i in range(200)]
    dec = StreamDecoder()
    for i, data in enumerate(frames):
        out = dec.feed(data)
        assert len(out) == 1, f"frame {i}: {len(out)} out"
    assert dec.stats.bytes_skipped == 0
    # A torn frame still gives way: its trailer holds the next frame's bytes, so it agrees with nothing.
    torn = frames[0] + frames[1][:500] + frames[2] + frames[3]
    assert [f.encode() for f in decode_stream(torn).frames] == [frames[0], frames[2], frames[3]]


def test_a_foreign_frame_inside_an_anchor_frame_does_not_displace_it() -> None:
    """A local clock of 0x57xx ms (22.3-22.5 s) puts a TOFSense header (57 00) at byte 880, whose 16 bytes
    end on the frame's 0xEE tail. With the reserved bytes at 883 making their sum 0xEE (1 in 256) it verifies;
    the real frame, which agrees with the one before it, stays (the emulator's 30-tag stream met this)."""
    rng = np.random.default_rng(5)
    base = rng.uniform(2, 20, (30, 8))
    frames = []
    for i in range(6):
        frame = AnchorFrame0.from_ranges(
            base + rng.normal(0, 0.05, base.shape),
            local_time_ms=22_300 + 20 * i,
            system_time_ms=100_000 + 20 * i,
        )
        raw = frame.encode()
        assert raw[880:882] == b"\x57\x00"  # 22,300-22,400 ms are all 0x57xx
        if i == 5:
            fill = (0xEE - sum(raw[880:895]) + sum(raw[883:887])) & 0xFF
            frame = dataclasses.replace(frame, reserved1=bytes([fill, 0, 0, 0]))
            raw = frame.encode()
            assert sum(raw[880:895]) & 0xFF == raw[895] == 0xEE
        frames.append(raw)
    assert [sum(f[880:895]) & 0xFF == 0xEE for f in frames] == [False] * 5 + [True]
    dec = StreamDecoder()
    out = [[f.encode() for f in dec.feed(raw)] for raw in frames]
    assert out[-1] == [frames[-1]]  # at once (the first frame, with nothing to agree with, may wait)
    assert [f for batch in out for f in batch] + [f.encode() for f in dec.flush()] == frames
    stats = dec.stats
    assert stats.displaced == 0 and stats.bytes_skipped == 0 and not stats.unsupported_by_type
