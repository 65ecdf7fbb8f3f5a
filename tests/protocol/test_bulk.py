"""Bulk decoding: agreement with the stream decoder, misaligned starts, garbage, and the range rows."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from protocol_samples import synthetic_frames

from uwbswarm.errors import ConfigError
from uwbswarm.protocol import AnchorFrame0, FrameType, NodeFrame2, NodeFrame3, NodeRange, Role, decode_stream
from uwbswarm.protocol.bulk import (
    decode_anchor_frames,
    decode_node_frame2,
    decode_node_frame3,
    decode_ranges,
    ranging_frames,
)
from uwbswarm.protocol.ranges import AnchorRanges, InterRanges, RangingFrames, ranges_from_frames
from uwbswarm.protocol.view import View

POOL = synthetic_frames()
ATOL_M = 1e-12


def _anchor_stream(n: int, seed: int) -> tuple[bytes, list[AnchorFrame0]]:
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(n):
        k = int(rng.integers(1, 31))
        dis = rng.uniform(0.3, 80.0, (k, 8))
        dis[rng.random((k, 8)) < 0.2] = np.nan
        pos = rng.uniform(-50, 50, (k, 3))
        frames.append(
            AnchorFrame0.from_ranges(dis, positions_m=pos, local_time_ms=20 * i, system_time_ms=7 + 20 * i)
        )
    return b"".join(f.encode() for f in frames), frames


def test_anchor_bulk_matches_the_frame_objects() -> None:
    data, frames = _anchor_stream(25, seed=1)
    arr = decode_anchor_frames(b"\x00\x55" + data[5:] + data)  # torn first frame, then 25 whole ones
    assert len(arr) == 24 + 25
    tail = slice(24, None)
    np.testing.assert_array_equal(arr.dis_cm[tail], [f.positional_distances_cm() for f in frames])
    np.testing.assert_array_equal(arr.block_id[tail], [[b.id for b in f.blocks] for f in frames])
    np.testing.assert_allclose(arr.pos_m[tail], [[b.pos_m for b in f.blocks] for f in frames], atol=ATOL_M)
    np.testing.assert_array_equal(arr.local_time_ms[tail], [f.local_time_ms for f in frames])
    np.testing.assert_array_equal(arr.system_time_ms[tail], [f.system_time_ms for f in frames])
    np.testing.assert_allclose(arr.voltage_v, 5.0)
    assert arr.dis_cm.shape == (49, 30, 8) and arr.dis_cm.dtype == np.uint16
    assert arr.pos_m.shape == (49, 30, 3) and arr.block_role.shape == (49, 30)
    assert np.isnan(arr.dis_m[arr.dis_cm == 0]).all()


def test_anchor_bulk_accepts_numpy_input_and_empty_input() -> None:
    data, _ = _anchor_stream(3, seed=2)
    assert len(decode_anchor_frames(np.frombuffer(data, dtype=np.uint8))) == 3
    assert len(decode_anchor_frames(b"")) == 0
    assert decode_anchor_frames(b"\x55\x00" * 10).dis_cm.shape == (0, 30, 8)


def test_node_bulk_matches_the_frame_objects() -> None:
    rng = np.random.default_rng(5)
    nf3 = [NodeFrame3.from_ranges(i % 3, [0, 1, 2, 3], rng.uniform(-1, 40, 4), i, 2 * i) for i in range(30)]
    nf2 = [
        NodeFrame2.from_ranges(i % 2, [0, 5], rng.uniform(0, 40, 2), i, 3 * i, pos_m=rng.uniform(-9, 9, 3))
        for i in range(20)
    ]
    data = b"\x55\x05\x10" + b"".join(
        a.encode() + b"\x55" + b.encode() for a, b in zip(nf3, nf2, strict=False)
    )
    data += b"".join(a.encode() for a in nf3[20:])
    a3, a2 = decode_node_frame3(data), decode_node_frame2(data)
    assert len(a3) == 30 and len(a2) == 20
    np.testing.assert_allclose(a3.dis_m, [n.dis_m for f in nf3 for n in f.nodes], atol=ATOL_M)
    np.testing.assert_array_equal(a3.block_frame, np.repeat(np.arange(30), 4))
    np.testing.assert_array_equal(a3.id, [f.id for f in nf3])
    np.testing.assert_allclose(a2.pos_m, [f.pos_m for f in nf2], atol=ATOL_M)
    np.testing.assert_allclose(a2.rx_rssi_db, -80.0)
    np.testing.assert_array_equal(a2.local_time_ms, [f.local_time_ms for f in nf2])
    stream = decode_stream(data, checks=None)
    assert a3.offsets.tolist() == [
        o for o, f in zip(stream.offsets, stream.frames, strict=True) if isinstance(f, NodeFrame3)
    ]


def test_node_bulk_rejects_bad_sums_and_lengths() -> None:
    good = NodeFrame3.from_ranges(1, [0, 1], [1.0, 2.0], 5, 6).encode()
    bad_sum = good[:-1] + bytes(((good[-1] + 1) & 0xFF,))
    bad_len = good[:2] + b"\xff\x00" + good[4:]
    arr = decode_node_frame3(bad_sum + bad_len + good)
    assert arr.offsets.tolist() == [2 * len(good)]


def _columns(rows: AnchorRanges | InterRanges) -> dict[str, np.ndarray]:
    return {f.name: getattr(rows, f.name) for f in dataclasses.fields(rows)}


@pytest.mark.parametrize("view", list(View))
def test_bulk_rows_equal_the_rows_from_stream_frames(view: View) -> None:
    """The bulk path and the frame-object path give the same rows (they share ranges_from_frames)."""
    data, _ = _anchor_stream(6, seed=3)
    rng = np.random.default_rng(9)
    nf2 = NodeFrame2.from_ranges(5, [0, 3], rng.uniform(1, 9, 2), local_time_ms=40, fp_rssi_db=[-85.0, -86.5])
    peer = NodeRange(Role.TAG, 2, 3.25, -80.0, -78.0, nf2.nodes[0].reserved)
    nf2 = dataclasses.replace(nf2, nodes=(*nf2.nodes, peer))
    data = b"garbage" + data[:1500] + b"".join(POOL) + nf2.encode() + data
    bulk = decode_ranges(data, view)
    stream = decode_stream(data, checks=None)  # random frames: no continuity to check
    # The frame-object path covers more frame types; keep the three the bulk path decodes, renumbered.
    kinds = (AnchorFrame0, NodeFrame2, NodeFrame3)
    pairs = [(o, f) for o, f in zip(stream.offsets, stream.frames, strict=True) if isinstance(f, kinds)]
    objects = ranges_from_frames(
        RangingFrames.from_frames([f for _, f in pairs], [o for o, _ in pairs]), view
    )
    assert len(bulk.anchor) > 50 and len(bulk.inter) == 1 and bulk.rssi == objects.rssi
    for got, want in ((bulk.anchor, objects.anchor), (bulk.inter, objects.inter)):
        for name, column in _columns(want).items():
            np.testing.assert_allclose(_columns(got)[name], column, atol=ATOL_M, err_msg=name)


def test_decode_ranges_ids_and_clock() -> None:
    dis = np.full((3, 8), np.nan)
    dis[0, 0], dis[2, 7] = 1.5, 2.25
    data = AnchorFrame0.from_ranges(dis, tag_ids=[4, 0xFF, 9], local_time_ms=1500, system_time_ms=7).encode()
    vendor = decode_ranges(data, View.VENDOR).anchor
    assert list(zip(vendor.tag_id.tolist(), vendor.anchor_id.tolist(), strict=True)) == [(4, 1), (9, 8)]
    positional = decode_ranges(data, "positional").anchor
    assert list(zip(positional.tag_id.tolist(), positional.anchor_id.tolist(), strict=True)) == [
        (1, 1),
        (3, 8),
    ]
    assert vendor.t.tolist() == [1.5, 1.5]  # local_time, not system_time
    node = decode_ranges(NodeFrame3.from_ranges(3, [1], [4.0], local_time_ms=250).encode(), View.VENDOR)
    a = node.anchor
    assert (a.tag_id.tolist(), a.anchor_id.tolist(), a.range_m.tolist()) == ([3], [1], [4.0])
    assert (a.fp_rssi_db.tolist(), a.rx_rssi_db.tolist(), a.t.tolist()) == ([-82.0], [-80.0], [0.25])
    assert node.rssi and not decode_ranges(data, View.VENDOR).rssi


def test_ranging_frames_orders_mixed_types_by_offset() -> None:
    a = AnchorFrame0.from_ranges(np.full((1, 8), 2.0), local_time_ms=10).encode()
    n = NodeFrame3.from_ranges(1, [0], [1.0], local_time_ms=20).encode()
    rf = ranging_frames(n + a + n)
    assert rf.offset.tolist() == [0, len(n), len(n) + len(a)]
    assert rf.frame_type.tolist() == [FrameType.NODE_FRAME3, FrameType.ANCHOR_FRAME0, FrameType.NODE_FRAME3]
    assert rf.anchor_frame.tolist() == [1] and rf.block_frame.tolist() == [0, 2]
    rows = decode_ranges(n + a + n, View.VENDOR).anchor
    assert rows.frame_index.tolist() == [0] + [1] * 8 + [2]


def test_decode_ranges_rejects_an_unknown_view() -> None:
    with pytest.raises(ConfigError, match="unknown view 'sideways'; expected one of positional, vendor"):
        decode_ranges(b"", view="sideways")


@settings(deadline=None, max_examples=100, suppress_health_check=[HealthCheck.too_slow])
@given(noise=st.binary(max_size=2000), cut=st.integers(0, 895), seed=st.integers(0, 2**16))
def test_bulk_and_stream_agree_on_noisy_anchor_streams(noise: bytes, cut: int, seed: int) -> None:
    data, _ = _anchor_stream(3, seed)
    data = data[cut:] + noise + data
    arr = decode_anchor_frames(data)
    stream = decode_stream(data, checks=None)
    anchors = [
        (o, f) for o, f in zip(stream.offsets, stream.frames, strict=True) if isinstance(f, AnchorFrame0)
    ]
    if len(anchors) == len(stream.frames):  # no other-type frame found in the noise
        assert arr.offsets.tolist() == [o for o, _ in anchors]
        np.testing.assert_array_equal(
            arr.dis_cm, np.array([f.positional_distances_cm() for _, f in anchors]).reshape(-1, 30, 8)
        )


def test_overlapping_verified_candidates_greedy_in_bulk_resynced_in_the_stream() -> None:
    """A false ``55 00`` whose byte 895 is 0xEE (inside the next real frame) wins the bulk greedy walk; the
    stream decoder gives it up for the real frame inside it, which the next frame follows (its rule 6)."""
    dis = np.full((22, 8), np.nan)
    dis[21, 6] = 609.28  # raw 0xEE00: frame byte 2 + 27*21 + 11 + 2*6 + 1 = 593 is 0xEE
    real = AnchorFrame0.from_ranges(dis).encode()
    assert real[593] == 0xEE
    data = b"\x55\x00" + bytes(300) + real + real
    arr = decode_anchor_frames(data)
    stream = decode_stream(data, chunk_size=512, checks=None)  # 609.28 m is beyond the rated range
    assert arr.offsets.tolist() == [0, 302 + 896]
    assert stream.offsets == [302, 302 + 896] and stream.stats.displaced == 1
