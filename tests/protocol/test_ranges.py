"""Frames to ranges in one place: golden frames, ids of every frame type, views, times, bad input."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from uwbswarm.errors import ConfigError, FrameError
from uwbswarm.protocol import (
    AnchorFrame0,
    AnchorRange,
    AoaNode,
    AoaNodeFrame0,
    FrameType,
    NodeFrame2,
    NodeFrame4,
    NodeFrame5,
    NodeRange,
    Role,
    SettingFrame0,
    TagFrame0,
    TagRanges,
    decode_frame,
    decode_stream,
)
from uwbswarm.protocol.ranges import Ranges, RangingFrames, ranges_from_frames
from uwbswarm.protocol.view import View, default_view

ATOL_M = 1e-9  # the one function only divides wire integers; golden values are given to the mm
GOLDEN_ATOL_M = 1e-3


def _vector(vectors: list[dict[str, Any]], vid: str) -> bytes:
    (v,) = [v for v in vectors if v["id"] == vid]
    return bytes.fromhex(v["hex"].replace(" ", ""))


def _golden(vectors: list[dict[str, Any]], vid: str) -> dict[str, Any]:
    (v,) = [v for v in vectors if v["id"] == vid]
    expected: dict[str, Any] = v["expected"]
    return expected


def _rows(ranges: Ranges) -> list[tuple[int, int, float]]:
    a = ranges.anchor
    return list(zip(a.tag_id.tolist(), a.anchor_id.tolist(), a.range_m.tolist(), strict=True))


def _tag_frame(dis: tuple[float, ...], tag_id: int = 1, local_time_ms: int = 10) -> TagFrame0:
    zeros = (0.0, 0.0, 0.0)
    return TagFrame0(
        tag_id, Role.TAG, zeros, zeros, dis, zeros, zeros, zeros, (1, 0, 0, 0), local_time_ms, 0, zeros, 5.0
    )


# --- golden frames of ../shared/data/nlink_vectors.json through the one function --------------------------


def test_golden_vendor_anchor_frame0(nlink_vectors: list[dict[str, Any]]) -> None:
    """The vendor's ANCHOR_FRAME0: blocks 0 and 2 valid (ids 0, 2); the 0xFF blocks hold random bytes."""
    frame = decode_frame(_vector(nlink_vectors, "nooploop_linktrack_anchorframe0"))
    expected = _golden(nlink_vectors, "nooploop_linktrack_anchorframe0")
    vendor = ranges_from_frames([frame], View.VENDOR)
    want = [
        (tag, j + 1, d)
        for tag, node in zip((0, 2), expected["nodes_valid_only"], strict=True)
        for j, d in enumerate(node["dis_m"])
        if d
    ]
    assert [(t, a) for t, a, _ in _rows(vendor)] == [(t, a) for t, a, _ in want]
    np.testing.assert_allclose(vendor.anchor.range_m, [d for _, _, d in want], atol=GOLDEN_ATOL_M)
    np.testing.assert_allclose(vendor.anchor.t, expected["local_time_ms"] / 1000.0)
    assert not vendor.rssi and len(vendor.inter) == 0
    # Positional: block k is tag k + 1, so the valid blocks are tags 1 and 3 -- and the random 0xFF blocks
    # become tags too, which is why a device's stream is read in the vendor view.
    positional = ranges_from_frames([frame], View.POSITIONAL)
    assert {1, 3} <= set(positional.anchor.tag_id.tolist())
    assert len(set(positional.anchor.tag_id.tolist())) > 2


def test_golden_tag_frame0(nlink_vectors: list[dict[str, Any]]) -> None:
    frame = decode_frame(_vector(nlink_vectors, "nooploop_linktrack_tagframe0"))
    expected = _golden(nlink_vectors, "nooploop_linktrack_tagframe0")
    r = ranges_from_frames([frame], View.POSITIONAL)
    # tag_id = the frame's id (1); anchors are the dis_arr slots + 1; the wire zeros give no rows.
    assert [(t, a) for t, a, _ in _rows(r)] == [(1, 1), (1, 2), (1, 3), (1, 4)]
    np.testing.assert_allclose(r.anchor.range_m, expected["dis_m"][:4], atol=GOLDEN_ATOL_M)
    assert r.anchor.t.tolist() == [expected["local_time_ms"] / 1000.0] * 4


@pytest.mark.parametrize(
    "vid", ["nooploop_linktrack_nodeframe3", "nooploop_linktrack_nodeframe5", "field_pb_nodeframe3_a"]
)
def test_golden_node_frames_keep_module_ids(nlink_vectors: list[dict[str, Any]], vid: str) -> None:
    frame = decode_frame(_vector(nlink_vectors, vid))
    expected = _golden(nlink_vectors, vid)
    r = ranges_from_frames([frame], View.POSITIONAL)
    assert r.anchor.tag_id.tolist() == [frame.id] * len(expected["nodes"])  # type: ignore[union-attr]
    assert r.anchor.anchor_id.tolist() == [n.id for n in frame.nodes]  # type: ignore[union-attr]
    for key in ("dis_m", "fp_rssi_db", "rx_rssi_db"):
        column = "range_m" if key == "dis_m" else key
        got = getattr(r.anchor, column)
        np.testing.assert_allclose(got, [n[key] for n in expected["nodes"]], atol=GOLDEN_ATOL_M)
    assert r.rssi and r.anchor.t[0] == expected["local_time_ms"] / 1000.0
    assert r.anchor.frame_type.tolist() == [int(frame.FRAME_TYPE)] * len(r.anchor)


def test_golden_field_capture_a_node_block_of_role_node_is_an_anchor_range(
    nlink_vectors: list[dict[str, Any]],
) -> None:
    frame = decode_frame(_vector(nlink_vectors, "field_pb_nodeframe3_a"))
    assert _rows(ranges_from_frames([frame], View.VENDOR)) == [(1, 0, pytest.approx(0.657, abs=ATOL_M))]


def test_golden_aoa_and_node_frame4(nlink_vectors: list[dict[str, Any]]) -> None:
    aoa = decode_frame(_vector(nlink_vectors, "nooploop_linktrack_aoa_nodeframe0"))
    r = ranges_from_frames([aoa], View.VENDOR)
    want = [n["dis_m"] for n in _golden(nlink_vectors, "nooploop_linktrack_aoa_nodeframe0")["nodes"]]
    np.testing.assert_allclose(r.anchor.range_m, want, atol=GOLDEN_ATOL_M)
    assert r.anchor.tag_id.tolist() == [0] * 4 and r.anchor.anchor_id.tolist() == [0, 1, 2, 3]
    nf4 = decode_frame(_vector(nlink_vectors, "manual_linktrack_nodeframe4"))
    expected = _golden(nlink_vectors, "manual_linktrack_nodeframe4")
    r4 = ranges_from_frames([nf4], View.VENDOR)
    want4 = [(t["id"], a["id"], a["dis_m"]) for t in expected["tags"] for a in t["anchors"]]
    assert [(t, a) for t, a, _ in _rows(r4)] == [(t, a) for t, a, _ in want4]
    np.testing.assert_allclose(r4.anchor.range_m, [d for _, _, d in want4], atol=GOLDEN_ATOL_M)
    assert not r4.rssi and np.isnan(r4.anchor.fp_rssi_db).all()


@pytest.mark.parametrize(
    "vid",
    [
        "nooploop_linktrack_nodeframe1",
        "field_pa_nodeframe3_zero_nodes",
        "manual_linktrack_nodeframe6_dr_mode1",
        "manual_system_common_frame0_ltp_b",
    ],
)
def test_golden_frames_without_ranges(nlink_vectors: list[dict[str, Any]], vid: str) -> None:
    r = ranges_from_frames([decode_frame(_vector(nlink_vectors, vid))], View.POSITIONAL)
    assert len(r.anchor) == 0 and len(r.inter) == 0
    assert r.anchor.tag_id.dtype == np.int64 and r.anchor.t.dtype == np.float64


@pytest.mark.parametrize(
    "vid", ["zhang2025_Environment0_Flying_straight_pt1_ch2", "zhang2025_Environment1_Flying_circle_pt10_ch2"]
)
def test_golden_zhang_frames_are_seven_uavs_by_position(
    nlink_vectors: list[dict[str, Any]], vid: str
) -> None:
    """Dis_anchor_label (8 x 7, cm; row = anchor A1..A8, column = UAV1..UAV7) comes back exactly."""
    frame = decode_frame(_vector(nlink_vectors, vid))
    expected = np.array(_golden(nlink_vectors, vid)["dataset_dis_anchor_label_cm"])
    r = ranges_from_frames([frame], View.POSITIONAL)
    table = np.zeros((8, 7))
    table[r.anchor.anchor_id - 1, r.anchor.tag_id - 1] = r.anchor.range_m
    np.testing.assert_allclose(table * 100.0, expected, atol=1e-6)
    assert sorted(set(r.anchor.tag_id.tolist())) == list(range(1, 8))
    assert sorted(set(r.anchor.anchor_id.tolist())) == list(range(1, 9))
    # The vendor view merges the UAVs onto the id bytes (0 and 1) and drops 0xFF blocks.
    assert set(ranges_from_frames([frame], View.VENDOR).anchor.tag_id.tolist()) <= {0, 1}


def test_golden_zhang_raw_stream(nlink_vectors: list[dict[str, Any]]) -> None:
    vid = "zhang2025_rawstream_Indoor_Range_error_Indoor_NLOS_CH5_7_data_hex10"
    stream = decode_stream(_vector(nlink_vectors, vid))
    expected = _golden(nlink_vectors, vid)
    frames = RangingFrames.from_frames(stream.frames, stream.offsets)
    r = ranges_from_frames(frames, View.POSITIONAL)
    assert r.anchor.offset.tolist() == expected["frame_offsets"]
    assert r.anchor.frame_index.tolist() == [0, 1, 2]
    assert r.anchor.tag_id.tolist() == [1, 1, 1] and r.anchor.anchor_id.tolist() == [1, 1, 1]
    np.testing.assert_allclose(
        r.anchor.range_m * 100.0, [f["block0_dis0_raw_cm"] for f in expected["frames"]]
    )
    np.testing.assert_allclose(r.anchor.t, [f["local_time_ms"] / 1000.0 for f in expected["frames"]])
    # Block 0 has id 0: the vendor view gives the same distances with tag_id 0.
    assert ranges_from_frames(frames, View.VENDOR).anchor.tag_id.tolist() == [0, 0, 0]


# --- every ranging frame type, ids, inter-node ranges ------------------------------------------------------


def test_every_ranging_frame_type_gives_rows() -> None:
    frames = [
        SettingFrame0(),  # counted in frame_index, no rows
        AnchorFrame0.from_ranges(np.array([[1.5] + [np.nan] * 7]), tag_ids=[6], local_time_ms=2000),
        _tag_frame((3.125, 0.0, 6.861, 0, 0, 0, 0, 0)),
        NodeFrame4(
            id=3,
            local_time_ms=4000,
            tags=(TagRanges(2, 4.4, (AnchorRange(0, 2.445), AnchorRange(1, 1.748))),),
        ),
        NodeFrame5(id=9, local_time_ms=5000, nodes=(NodeRange(3, 70000, 2.85, -90.5, -79.5),)),
        AoaNodeFrame0(id=4, local_time_ms=6000, nodes=(AoaNode(1, 0, 0.767, 0.5, -80.0, -75.5),)),
    ]
    rf = RangingFrames.from_frames(frames, offsets=[0, 10, 20, 30, 40, 50])
    for view, first_tag in ((View.POSITIONAL, 1), (View.VENDOR, 6)):
        r = ranges_from_frames(rf, view)
        a = r.anchor
        columns = (a.frame_index, a.offset, a.tag_id, a.anchor_id)
        assert list(zip(*(c.tolist() for c in columns), strict=True)) == [
            (1, 10, first_tag, 1),
            (2, 20, 1, 1),
            (2, 20, 1, 3),
            (3, 30, 2, 0),
            (3, 30, 2, 1),
            (4, 40, 9, 70000),
            (5, 50, 4, 0),
        ]
        np.testing.assert_allclose(a.range_m, [1.5, 3.125, 6.861, 2.445, 1.748, 2.85, 0.767], atol=ATOL_M)
        assert a.t.tolist() == [2.0, 0.01, 0.01, 4.0, 4.0, 5.0, 6.0]
        assert a.frame_type[-1] == FrameType.AOA_NODE_FRAME0 and a.frame_type[0] == FrameType.ANCHOR_FRAME0
        np.testing.assert_array_equal(a.rx_rssi_db[-2:], [-79.5, -75.5])
        assert np.isnan(a.fp_rssi_db[:5]).all() and r.rssi and r.view is view


def test_anchor_frame0_ids_are_one_based() -> None:
    dis = np.full((3, 8), np.nan)
    dis[0, 0], dis[2, 7] = 1.5, 2.25
    frame = AnchorFrame0.from_ranges(dis, tag_ids=[4, 0xFF, 9], local_time_ms=1500)
    positional = ranges_from_frames([frame], "positional")
    assert _rows(positional) == [(1, 1, 1.5), (3, 8, 2.25)]  # block k -> k + 1, slot j (A_j) -> j + 1
    assert _rows(ranges_from_frames([frame], "VENDOR")) == [(4, 1, 1.5), (9, 8, 2.25)]
    # A 0xFF block with distances: a tag by position, left out by the vendor view.
    dis[1, 3] = 7.0
    frame = AnchorFrame0.from_ranges(dis, tag_ids=[4, 0xFF, 9])
    assert _rows(ranges_from_frames([frame], View.POSITIONAL))[1] == (2, 4, 7.0)
    assert [t for t, _, _ in _rows(ranges_from_frames([frame], View.VENDOR))] == [4, 9]


def test_inter_node_ranges_from_tag_blocks() -> None:
    base = NodeFrame2.from_ranges(node_id=4, anchor_ids=[2, 0], distances_m=[3.0, 4.5], local_time_ms=77)
    pad = base.nodes[0].reserved
    peers = (NodeRange(Role.TAG, 1, 2.0, -80.0, -78.0, pad), NodeRange(Role.TAG, 6, 9.5, -81.0, -79.0, pad))
    frame = dataclasses.replace(base, nodes=base.nodes + peers)
    r = ranges_from_frames([frame], View.VENDOR)
    assert _rows(r) == [(4, 2, pytest.approx(3.0)), (4, 0, pytest.approx(4.5))]
    assert r.inter.node_a.tolist() == [4, 4] and r.inter.node_b.tolist() == [1, 6]
    np.testing.assert_allclose(r.inter.range_m, [2.0, 9.5], atol=ATOL_M)
    np.testing.assert_allclose(r.inter.rx_rssi_db, [-78.0, -79.0])
    assert r.inter.t.tolist() == [0.077, 0.077] and r.inter.frame_type.tolist() == [FrameType.NODE_FRAME2] * 2
    # In NODE_FRAME5 (DR_MODE1) the role byte holds a node number: a 2 there is not a TAG.
    nf5 = NodeFrame5(id=1, nodes=(NodeRange(Role.TAG, 7, 1.25, -80.0, -78.0),))
    r5 = ranges_from_frames([nf5], View.VENDOR)
    assert _rows(r5) == [(1, 7, 1.25)] and len(r5.inter) == 0


def test_rows_of_interleaved_frame_types_stay_in_frame_order() -> None:
    anchor = AnchorFrame0.from_ranges(np.full((1, 8), 2.0), local_time_ms=100)
    node = NodeFrame5(id=3, local_time_ms=120, nodes=(NodeRange(Role.ANCHOR, 0, 1.0, -80.0, -78.0),))
    tag = _tag_frame((5.0,) + (0.0,) * 7, tag_id=2, local_time_ms=140)
    r = ranges_from_frames([anchor, node, tag, anchor, node], View.POSITIONAL)
    assert r.anchor.frame_index.tolist() == [0] * 8 + [1, 2] + [3] * 8 + [4]
    assert r.anchor.t.tolist() == [0.1] * 8 + [0.12, 0.14] + [0.1] * 8 + [0.12]


def test_time_falls_back_to_arrival_then_frame_index() -> None:
    frames = RangingFrames.from_frames(
        [AnchorFrame0.from_ranges(np.full((1, 8), 2.0))] * 3, arrival_s=[5.5, float("nan"), 7.0]
    )
    clockless = dataclasses.replace(frames, local_time_ms=np.array([-1, -1, 250], dtype=np.int64))
    t = ranges_from_frames(clockless, View.VENDOR).anchor.t
    assert t[::8].tolist() == [5.5, 1.0, 0.25]  # arrival; frame index; the frame's own clock


# --- bad input ---------------------------------------------------------------------------------------------


def test_unknown_view_is_one_line_config_error() -> None:
    with pytest.raises(
        ConfigError, match="unknown view 'diagonal'; expected one of positional, vendor"
    ) as exc:
        ranges_from_frames([], view="diagonal")
    assert "\n" not in str(exc.value)
    assert View.parse(" Positional ") is View.POSITIONAL


def test_mismatched_inputs() -> None:
    with pytest.raises(FrameError, match="2 offsets for 1 frames"):
        RangingFrames.from_frames([SettingFrame0()], offsets=[0, 1])
    frames = RangingFrames.from_frames([AnchorFrame0.from_ranges(np.full((1, 8), 2.0))])
    with pytest.raises(FrameError, match="anchor_frame points outside the 1 frames"):
        dataclasses.replace(frames, anchor_frame=np.array([3], dtype=np.int64))
    with pytest.raises(FrameError, match="columns of one group differ in length"):
        dataclasses.replace(frames, tag_id=np.array([3], dtype=np.int64))


@pytest.mark.parametrize(
    ("source", "view"),
    [
        ("Raw_data/x/data_hex_orgin_ch2.mat", View.POSITIONAL),
        ("data_hex1.MAT", View.POSITIONAL),
        ("replay:capture.bin", View.VENDOR),
        ("capture.bin", View.VENDOR),
        ("/dev/ttyUSB0", View.VENDOR),
    ],
)
def test_default_view_follows_the_capture(source: str, view: View) -> None:
    assert default_view(source) is view
