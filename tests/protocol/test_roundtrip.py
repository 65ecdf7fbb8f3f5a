"""Exact round trips on arbitrary valid frames: every byte, reserved ones included, survives decode/encode."""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uwbswarm.protocol import FrameType, StreamDecoder, decode_frame
from uwbswarm.protocol.wire import ANCHOR_TAIL, check_sum

ROUND_TRIP = settings(deadline=None, max_examples=200, suppress_health_check=[HealthCheck.too_slow])

# (fixed part, block size) of the NODE frames with fixed-size blocks.
_FIXED_BLOCKS = {
    FrameType.NODE_FRAME1: (27, 20),
    FrameType.NODE_FRAME2: (119, 13),
    FrameType.NODE_FRAME3: (21, 7),
    FrameType.AOA_NODE_FRAME0: (21, 11),
    FrameType.NODE_FRAME5: (24, 10),
}
_FIXED_LENGTH = {
    FrameType.ANCHOR_FRAME0: 896,
    FrameType.TAG_FRAME0: 128,
    FrameType.SETTING_FRAME0: 128,
    FrameType.SYSTEM_COMMON_FRAME0: 32,
}
# float32 fields: a signalling NaN comes back quiet (Python floats are doubles), so keep them quiet here.
_F32 = {
    FrameType.TAG_FRAME0: [*range(46, 70, 4), *range(88, 104, 4)],
    FrameType.NODE_FRAME2: [*range(40, 64, 4), *range(82, 98, 4)],
}


def _quiet_nans(ftype: FrameType, frame: bytearray) -> None:
    for off in _F32.get(ftype, []):
        v = int.from_bytes(frame[off : off + 4], "little")
        if (v >> 23) & 0xFF == 0xFF and v & 0x7FFFFF:
            frame[off : off + 4] = (v | 0x400000).to_bytes(4, "little")


def _seal(ftype: FrameType, frame: bytearray) -> bytes:
    _quiet_nans(ftype, frame)
    if ftype is FrameType.ANCHOR_FRAME0:
        frame[-1] = ANCHOR_TAIL
    else:
        frame[-1] = check_sum(frame[:-1])
    return bytes(frame)


@st.composite
def valid_frames(draw: st.DrawFn) -> bytes:
    ftype = draw(st.sampled_from(list(FrameType)))
    head = ftype.header
    if ftype in _FIXED_LENGTH:
        body = draw(st.binary(min_size=_FIXED_LENGTH[ftype] - 3, max_size=_FIXED_LENGTH[ftype] - 3))
        return _seal(ftype, bytearray(head + body + b"\x00"))
    if ftype is FrameType.ERROR_FRAME0:
        return _seal(
            ftype, bytearray(head + b"\x20\x00" + draw(st.binary(min_size=27, max_size=27)) + b"\x00")
        )
    if ftype in _FIXED_BLOCKS:
        fixed, size = _FIXED_BLOCKS[ftype]
        n = draw(st.integers(0, 12))
        rest = draw(st.binary(min_size=fixed - 5, max_size=fixed - 5)) + bytes((n,))
        rest += draw(st.binary(min_size=n * size, max_size=n * size))
    elif ftype in (FrameType.NODE_FRAME0, FrameType.NODE_FRAME6):
        id_size = 1 if ftype is FrameType.NODE_FRAME0 else 4
        fixed = 11 if id_size == 1 else 14
        datas = draw(st.lists(st.binary(max_size=40), max_size=6))
        rest = draw(st.binary(min_size=fixed - 5, max_size=fixed - 5)) + bytes((len(datas),))
        for d in datas:
            rest += (
                draw(st.binary(min_size=1 + id_size, max_size=1 + id_size)) + len(d).to_bytes(2, "little") + d
            )
    else:  # NODE_FRAME4: tags with their anchor lists
        tags = draw(st.lists(st.integers(0, 8), max_size=6))
        rest = draw(st.binary(min_size=16, max_size=16)) + bytes((len(tags),))
        for n in tags:
            rest += (
                draw(st.binary(min_size=4, max_size=4))
                + bytes((n,))
                + draw(st.binary(min_size=4 * n, max_size=4 * n))
            )
    length = 4 + len(rest) + 1
    return _seal(ftype, bytearray(head + length.to_bytes(2, "little") + rest + b"\x00"))


@ROUND_TRIP
@given(raw=valid_frames())
def test_any_valid_frame_round_trips_exactly(raw: bytes) -> None:
    frame = decode_frame(raw)
    assert frame.encode() == raw
    assert type(frame).decode(raw).encode() == raw


@settings(deadline=None, max_examples=100, suppress_health_check=[HealthCheck.too_slow])
@given(frames=st.lists(valid_frames(), min_size=1, max_size=6), size=st.integers(1, 600))
def test_streams_of_valid_frames_come_back_whole(frames: list[bytes], size: int) -> None:
    data = b"".join(frames)
    dec = StreamDecoder(checks=None)  # random frames: no continuity to check
    got = []
    for i in range(0, len(data), size):
        got += dec.feed_with_offsets(data[i : i + size])
    # A frame with a header pair inside it that runs past its end waits for the next frame (the resync
    # rule); the last one comes out at the end of the input.
    got += dec.flush_with_offsets()
    # Rarely an earlier false header that passes its check claims a frame; it then covers that frame.
    offsets = [0]
    for raw in frames[:-1]:
        offsets.append(offsets[-1] + len(raw))
    by_offset = {o: f.encode() for o, f in got}
    for off, raw in zip(offsets, frames, strict=True):
        if off in by_offset:
            assert by_offset[off] == raw
        else:
            assert any(o < off < o + len(r) for o, r in by_offset.items())
