"""Bulk decoding: agreement with the stream decoder, misaligned starts, garbage, and the tidy table."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from protocol_samples import synthetic_frames

from uwbswarm.protocol import AnchorFrame0, NodeFrame2, NodeFrame3, decode_stream
from uwbswarm.protocol.bulk import (
    View,
    decode_anchor_frames,
    decode_node_frame2,
    decode_node_frame3,
    ranges_frame,
)
from uwbswarm.protocol.ranges import ranges_from_frames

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
    stream = decode_stream(data)
    assert a3.offsets.tolist() == [
        o for o, f in zip(stream.offsets, stream.frames, strict=True) if isinstance(f, NodeFrame3)
    ]


def test_node_bulk_rejects_bad_sums_and_lengths() -> None:
    good = NodeFrame3.from_ranges(1, [0, 1], [1.0, 2.0], 5, 6).encode()
    bad_sum = good[:-1] + bytes(((good[-1] + 1) & 0xFF,))
    bad_len = good[:2] + b"\xff\x00" + good[4:]
    arr = decode_node_frame3(bad_sum + bad_len + good)
    assert arr.offsets.tolist() == [2 * len(good)]


def test_ranges_frame_equals_the_table_from_stream_frames() -> None:
    data, _ = _anchor_stream(6, seed=3)
    data = b"garbage" + data[:1500] + b"".join(POOL) + data
    stream = decode_stream(data)
    for view in ("vendor", "positional"):
        bulk = ranges_frame(data, view=view)
        # The frame-object table covers more frame types; keep the three the bulk path handles.
        objects = ranges_from_frames(stream.frames, stream.offsets, view=view)
        objects = objects[objects["frame_type"].isin(["ANCHOR_FRAME0", "NODE_FRAME2", "NODE_FRAME3"])]
        kinds = (AnchorFrame0, NodeFrame2, NodeFrame3)
        kept = [o for o, f in zip(stream.offsets, stream.frames, strict=True) if isinstance(f, kinds)]
        objects = objects.assign(frame_index=np.searchsorted(kept, objects["offset"])).reset_index(drop=True)
        objects["frame_type"] = objects["frame_type"].astype(str).astype("category")
        pd.testing.assert_frame_equal(bulk, objects, check_categorical=False, check_dtype=False)


def test_ranges_frame_columns_and_views() -> None:
    dis = np.full((3, 8), np.nan)
    dis[0, 0], dis[2, 7] = 1.5, 2.25
    frame = AnchorFrame0.from_ranges(dis, tag_ids=[4, 0xFF, 9], system_time_ms=1500)
    data = frame.encode()
    vendor = ranges_frame(data)
    assert list(vendor.columns) == [
        "frame_index",
        "offset",
        "frame_type",
        "time_s",
        "tag_id",
        "anchor_id",
        "range_m",
    ]
    assert vendor[["tag_id", "anchor_id", "range_m"]].values.tolist() == [[4, 0, 1.5], [9, 7, 2.25]]
    positional = ranges_frame(data, view=View.POSITIONAL)
    assert positional[["tag_id", "anchor_id"]].values.tolist() == [[0, 0], [2, 7]]
    assert vendor["time_s"].tolist() == [1.5, 1.5]
    node = ranges_frame(NodeFrame3.from_ranges(3, [1], [4.0], local_time_ms=250).encode())
    assert node[["tag_id", "anchor_id", "range_m", "fp_rssi_db", "rx_rssi_db"]].values.tolist() == [
        [3, 1, 4.0, -82.0, -80.0]
    ]
    assert node["time_s"].tolist() == [0.25]  # no system_time in any frame: local_time


def test_ranges_frame_rejects_an_unknown_view() -> None:
    with pytest.raises(ValueError, match="expected one of vendor, positional"):
        ranges_frame(b"", view="sideways")


@settings(deadline=None, max_examples=100, suppress_health_check=[HealthCheck.too_slow])
@given(noise=st.binary(max_size=2000), cut=st.integers(0, 895), seed=st.integers(0, 2**16))
def test_bulk_and_stream_agree_on_noisy_anchor_streams(noise: bytes, cut: int, seed: int) -> None:
    data, _ = _anchor_stream(3, seed)
    data = data[cut:] + noise + data
    arr = decode_anchor_frames(data)
    stream = decode_stream(data)
    anchors = [
        (o, f) for o, f in zip(stream.offsets, stream.frames, strict=True) if isinstance(f, AnchorFrame0)
    ]
    if len(anchors) == len(stream.frames):  # no other-type frame found in the noise
        assert arr.offsets.tolist() == [o for o, _ in anchors]
        np.testing.assert_array_equal(
            arr.dis_cm, np.array([f.positional_distances_cm() for _, f in anchors]).reshape(-1, 30, 8)
        )


def test_overlapping_verified_candidates_resolve_like_the_stream_decoder() -> None:
    """A false ``55 00`` whose byte 895 is 0xEE (inside the next real frame) wins the greedy walk."""
    dis = np.full((22, 8), np.nan)
    dis[21, 6] = 609.28  # raw 0xEE00: frame byte 2 + 27*21 + 11 + 2*6 + 1 = 593 is 0xEE
    real = AnchorFrame0.from_ranges(dis).encode()
    assert real[593] == 0xEE
    data = b"\x55\x00" + bytes(300) + real + real
    arr = decode_anchor_frames(data)
    stream = decode_stream(data, chunk_size=512)
    assert arr.offsets.tolist() == stream.offsets == [0, 302 + 896]
