"""Single-frame decode/encode: golden vectors, exact round trips, the failure table, builders and enums."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from protocol_samples import NOT_LINKTRACK, synthetic_frames, vector_bytes

from uwbswarm.errors import ConfigError, FrameError
from uwbswarm.protocol import (
    FRAME_CLASSES,
    AnchorFrame0,
    FrameType,
    NodeFrame0,
    NodeFrame2,
    NodeFrame3,
    NodeFrame4,
    Role,
    SettingFrame0,
    TagFrame0,
    decode_frame,
    encode_frame,
)
from uwbswarm.protocol.wire import check_sum

DEFAULT_ATOL = 1e-9  # when a vector gives no tolerance: decoded values are exact decimal fractions

# Vector keys -> attribute names of our frames (the vectors use the vendor parser's names).
_RENAME = {
    "pos_3d_m": "pos_m",
    "vel_3d_mps": "vel_mps",
    "imu_gyro_3d": "gyro_radps",
    "imu_acc_3d": "acc_mps2",
    "eop_3d_m": "eop_m",
}


def _attr(obj: Any, key: str) -> Any:
    if key == "angle_3d_deg":
        return [math.degrees(a) for a in obj.angle_rad]
    if key == "angle_deg":
        return math.degrees(obj.angle_rad)
    if key == "data_hex":
        return obj.data.hex()
    if key == "data_length":
        return len(obj.data)
    if key == "voltage_v" and hasattr(obj, "tag_voltage_v"):
        return obj.tag_voltage_v
    if key == "id" and hasattr(obj, "tag_id"):
        return obj.tag_id
    return getattr(obj, _RENAME.get(key, key))


def _assert_matches(expected: Any, actual: Any, tol: dict[str, float], key: str, where: str) -> None:
    atol = tol.get(key, tol.get("default_abs", DEFAULT_ATOL))
    if isinstance(expected, dict):
        for k, v in expected.items():
            _assert_matches(v, _attr(actual, k), tol, k, f"{where}.{k}")
    elif isinstance(expected, list) and expected and isinstance(expected[0], dict):
        assert len(actual) == len(expected), where
        for i, (e, a) in enumerate(zip(expected, actual, strict=True)):
            _assert_matches(e, a, tol, key, f"{where}[{i}]")
    elif isinstance(expected, str):
        assert actual == expected, where
    else:
        np.testing.assert_allclose(
            np.asarray(actual, dtype=float),
            np.asarray(expected, dtype=float),
            atol=atol,
            rtol=0,
            err_msg=where,
        )


def _expected_fields(vector: dict[str, Any]) -> dict[str, Any]:
    exp = dict(vector["expected"])
    if "nodes_valid_only" in exp:
        exp["valid_tags"] = exp.pop("nodes_valid_only")
    exp.pop("checksum", None)  # a sentence, verified by decoding at all
    if "valid_node_count" in exp:
        exp["nodes"] = [{}] * exp.pop("valid_node_count")
    return exp


def _single_frame_vectors(nlink_vectors: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [v for v in nlink_vectors if v["kind"] == "single_frame" and v["frame_type"] not in NOT_LINKTRACK]


def test_every_linktrack_golden_frame_decodes_to_its_expected_values(
    nlink_vectors: list[dict[str, Any]],
) -> None:
    checked = 0
    for vector in _single_frame_vectors(nlink_vectors):
        frame = decode_frame(vector_bytes(vector))
        assert frame.FRAME_TYPE is FrameType.parse(vector["frame_type"]), vector["id"]
        assert len(frame.encode()) == vector["length"]
        exp = _expected_fields(vector)
        if "dataset_dis_anchor_label_cm" in exp:
            assert isinstance(frame, AnchorFrame0)
            # Dataset matrix: row = anchor A1..A8 (dis0..dis7), column = UAV u = block u-1 by position.
            label = np.asarray(exp.pop("dataset_dis_anchor_label_cm"))
            np.testing.assert_array_equal(frame.positional_distances_cm()[:7].T, label)
            assert [b.id for b in frame.blocks[:8]] == exp.pop("block_ids_0_to_7")
        for key, value in exp.items():
            actual = frame.valid_tags() if key == "valid_tags" else _attr(frame, key)
            _assert_matches(value, actual, vector["tolerance"], key, f"{vector['id']}.{key}")
        checked += 1
    assert checked >= 12


def test_tofsense_vectors_are_out_of_scope(nlink_vectors: list[dict[str, Any]]) -> None:
    """TOFSense frames share the framing but are not LinkTrack frames: rejected as unknown headers."""
    tof = [v for v in nlink_vectors if v["frame_type"] in NOT_LINKTRACK]
    assert tof
    for vector in tof:
        with pytest.raises(FrameError, match="field 'header'"):
            decode_frame(vector_bytes(vector))


def test_golden_frames_round_trip_exactly(nlink_vectors: list[dict[str, Any]]) -> None:
    for vector in _single_frame_vectors(nlink_vectors):
        raw = vector_bytes(vector)
        frame = decode_frame(raw)
        assert encode_frame(frame) == raw, vector["id"]
        assert type(frame).decode(frame.encode()) == frame


def test_golden_raw_stream_frames(vectors_by_id: dict[str, dict[str, Any]]) -> None:
    vector = vectors_by_id["zhang2025_rawstream_Indoor_Range_error_Indoor_NLOS_CH5_7_data_hex10"]
    raw = vector_bytes(vector)
    exp = vector["expected"]
    for offset, e in zip(exp["frame_offsets"], exp["frames"], strict=True):
        f = decode_frame(raw, offset)
        assert isinstance(f, AnchorFrame0)
        assert f.blocks[0].id == e["block0_id"]
        assert f.positional_distances_cm()[0, 0] == e["block0_dis0_raw_cm"]
        assert (f.local_time_ms, f.system_time_ms) == (e["local_time_ms"], e["system_time_ms"])
        assert round(f.voltage_v * 1000) == e["voltage_raw"]
        assert (f.node_id, f.node_role) == (e["id"], e["role"])
        assert f.node_role is Role.ANCHOR
        assert len(f.valid_tags()) == 1


def test_field_log_notes_signed_distance_and_flipped_check(vectors_by_id: dict[str, dict[str, Any]]) -> None:
    raw = bytearray(vector_bytes(vectors_by_id["field_pb_nodeframe3_a"]))
    flipped = bytes(raw[:-1]) + bytes((raw[-1] ^ 0xFF,))
    with pytest.raises(FrameError, match="field 'checksum'"):
        decode_frame(flipped)
    raw[23:26] = b"\xff\xff\xff"
    raw[-1] = check_sum(raw[:-1])
    frame = decode_frame(bytes(raw))
    assert isinstance(frame, NodeFrame3)
    assert frame.nodes[0].dis_m == pytest.approx(-0.001, abs=1e-12)


def test_anchor_frame_views_differ_on_invalid_blocks(vectors_by_id: dict[str, dict[str, Any]]) -> None:
    """The vendor view drops block 5 (id 0xFF) which the dataset still uses for UAV6."""
    frame = decode_frame(vector_bytes(vectors_by_id["zhang2025_Environment1_Flying_circle_pt10_ch2"]))
    assert isinstance(frame, AnchorFrame0)
    vendor_ids = [t.id for t in frame.valid_tags()]
    assert vendor_ids == [0, 0, 1, 0, 1, 1]  # blocks 0-4 and 6; their id bytes repeat
    positional = frame.positional_distances_cm()
    assert positional.shape == (30, 8) and positional.dtype == np.uint16
    assert positional[5, 0] == 1164 and not frame.blocks[5].valid


def test_synthetic_frames_of_every_type_round_trip() -> None:
    seen = set()
    for raw in synthetic_frames():
        frame = decode_frame(raw)
        seen.add(frame.FRAME_TYPE)
        assert frame.encode() == raw
        assert decode_frame(frame.encode()) == frame
    assert seen == set(FrameType) == set(FRAME_CLASSES)


def test_decode_with_offset_and_trailing_bytes() -> None:
    raw = synthetic_frames()[5]
    frame = decode_frame(b"\x00" * 7 + raw + b"junk", offset=7)
    assert frame == decode_frame(raw)


def _nf3() -> bytes:
    return NodeFrame3.from_ranges(1, [0, 1], [1.0, 2.0], 5, 6).encode()


def _with_sum(raw: bytearray) -> bytes:
    raw[-1] = check_sum(raw[:-1])
    return bytes(raw)


def _anchor() -> bytes:
    return AnchorFrame0.from_ranges(np.ones((1, 8))).encode()


def _set(raw: bytes, index: int, value: bytes, fix_sum: bool = True) -> bytes:
    b = bytearray(raw)
    b[index : index + len(value)] = value
    return _with_sum(b) if fix_sum else bytes(b)


FAILURES = [
    ("bad header", b"\x56\x00" + _anchor()[2:], "offset 0: field 'header' is 56 00"),
    ("bad function mark", b"\x55\x0b" + _nf3()[2:], "field 'header' is 55 0B"),
    ("bad anchor tail", _anchor()[:-1] + b"\x00", r"field 'tail' \(byte 895\) is 0x00; expected 0xEE"),
    ("bad sum", _nf3()[:-1] + bytes(((_nf3()[-1] + 1) & 0xFF,)), "field 'checksum' .* expected 0x"),
    ("truncated anchor", _anchor()[:500], "truncated, 500 of 896 byte"),
    ("truncated node", _nf3()[:-1], "truncated, 35 of 36 byte"),
    ("header only", b"\x55", "truncated, 1 byte"),
    ("empty", b"", "truncated, 0 byte"),
    ("no length yet", b"\x55\x05\x10", "truncated, 3 byte"),
    ("bogus huge length", _set(_nf3(), 2, b"\xff\xff", False), "field 'length' is 65535; expected 22..1807"),
    ("length below fixed part", _set(_nf3(), 2, b"\x05\x00", False), "field 'length' is 5; expected 22"),
    (
        "count contradicts length",
        _set(_nf3(), 20, b"\x03"),
        "field 'length' is 36; expected 43 for valid_node_count 3",
    ),
]


@pytest.mark.parametrize(("name", "raw", "pattern"), FAILURES, ids=[f[0] for f in FAILURES])
def test_failure_table(name: str, raw: bytes, pattern: str) -> None:
    with pytest.raises(FrameError, match=pattern):
        decode_frame(raw)


def test_failure_names_the_offset() -> None:
    with pytest.raises(FrameError, match="NODE_FRAME3 at offset 3: field 'checksum'"):
        decode_frame(b"abc" + _nf3()[:-1] + b"\x00", offset=3)


def test_data_block_length_past_frame_end() -> None:
    raw = bytearray(NodeFrame0(nodes=()).encode()[:-1])
    raw[10] = 1  # one node ...
    raw += b"\x01\x02\xff\x00"  # ... claiming 255 data bytes
    raw[2:4] = (len(raw) + 1).to_bytes(2, "little")
    raw.append(0)
    with pytest.raises(FrameError, match="field 'data_length' is 255"):
        decode_frame(_with_sum(raw))


def test_node_frame4_anchor_quantity_past_frame_end() -> None:
    raw = bytearray(NodeFrame4(tags=()).encode()[:-1])
    raw[20] = 1
    raw += b"\x02\x00\x00\x58\x09"  # tag 2 with 9 anchors but no anchor bytes
    raw[2:4] = (len(raw) + 1).to_bytes(2, "little")
    raw.append(0)
    with pytest.raises(FrameError, match="field 'anchor_quantity' is 9"):
        decode_frame(_with_sum(raw))


def test_class_decode_rejects_another_type() -> None:
    with pytest.raises(FrameError, match="TAG_FRAME0 at offset 0: field 'header' is 55 05; expected 55 01"):
        TagFrame0.decode(_nf3())


@pytest.mark.parametrize(
    ("build", "pattern"),
    [
        (lambda: AnchorFrame0.from_ranges(np.full((1, 8), 700.0)), "dis_m"),
        (lambda: AnchorFrame0.from_ranges(np.ones((31, 8))), r"shape \(31, 8\)"),
        (lambda: AnchorFrame0.from_ranges(np.ones((2, 8)), tag_ids=[1]), "tag_ids shape"),
        (lambda: AnchorFrame0.from_ranges(np.ones((1, 8)), positions_m=[[9000.0, 0, 0]]), "pos_m"),
        (lambda: NodeFrame3.from_ranges(1, [0, 1], [1.0]), "anchor_ids shape"),
        (lambda: NodeFrame3.from_ranges(300, [0], [1.0]), "field 'id' = 300 does not fit u8"),
        (lambda: NodeFrame3.from_ranges(1, [0], [9000.0]), "field 'dis_m' = 9000.0 .* does not fit i24"),
        (lambda: NodeFrame3.from_ranges(1, range(256), np.ones(256)), "256 nodes"),
        (lambda: SettingFrame0(anchors_m=((0.0, 0.0, 0.0),)), "anchors_m holds 1 anchors"),
        (lambda: NodeFrame2(reserved0=b"\x00"), "field 'reserved0' has 1 byte"),
    ],
)
def test_encode_rejects_values_that_do_not_fit(build: Any, pattern: str) -> None:
    with pytest.raises(FrameError, match=pattern):
        build().encode()


def test_from_ranges_builds_the_frames_the_emulator_needs() -> None:
    dis = np.array([[1.234, np.nan, 3.0, 0, 0, 0, 0, 0], [2.0] * 8])
    frame = AnchorFrame0.from_ranges(dis, tag_ids=[3, 5], local_time_ms=20, system_time_ms=40, node_id=1)
    back = decode_frame(frame.encode())
    assert back == frame
    assert isinstance(back, AnchorFrame0)
    assert [t.id for t in back.valid_tags()] == [3, 5]
    assert back.blocks[2].id == 0xFF and back.blocks[2].role == 0xFF
    np.testing.assert_array_equal(back.positional_distances_cm()[0, :3], [123, 0, 300])
    assert back.reserved0 == b"\xff" * 67 and back.node_role is Role.ANCHOR
    nf2 = NodeFrame2.from_ranges(7, [0, 1, 2], [1.5, np.nan, 2.25], local_time_ms=5, rx_rssi_db=-77.5)
    assert [(n.id, n.dis_m, n.rx_rssi_db) for n in nf2.nodes] == [(0, 1.5, -77.5), (2, 2.25, -77.5)]
    assert decode_frame(nf2.encode()) == nf2


def test_enums_accept_strings_and_list_valid_values() -> None:
    assert FrameType.parse("anchor_frame0") is FrameType.ANCHOR_FRAME0
    assert FrameType.parse("LINKTRACK_NODE_FRAME3") is FrameType.NODE_FRAME3
    assert FrameType.parse(FrameType.NODE_FRAME3) is FrameType.NODE_FRAME3
    assert FrameType(0x5505) is FrameType.NODE_FRAME3
    assert FrameType.NODE_FRAME3.header == b"\x55\x05"
    assert Role.parse("tag") is Role.TAG
    with pytest.raises(ConfigError, match="unknown role 'pilot'; expected one of NODE, ANCHOR, TAG"):
        Role.parse("pilot")


def test_setting_frame_decodes_invalid_anchor_marker() -> None:
    raw = bytearray(SettingFrame0().encode())
    raw[37:40] = (0x800260).to_bytes(3, "little")
    frame = decode_frame(_with_sum(raw))
    assert isinstance(frame, SettingFrame0)
    assert frame.anchors_m[0][0] == -8388.0
