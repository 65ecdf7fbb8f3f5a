"""Frames of other Nooploop products: recognised by header and sum, counted as unsupported, never nothing."""

from __future__ import annotations

from typing import Any

import pytest
from protocol_samples import iot_frame, synthetic_frames, vector_bytes

from uwbswarm.protocol import NodeFrame3, decode_stream
from uwbswarm.protocol.foreign import FOREIGN_SPECS, foreign_length

POOL = synthetic_frames()


def test_tofsense_vectors_are_counted_not_reported_as_nothing(
    vectors_by_id: dict[str, dict[str, Any]],
) -> None:
    tof_m = vector_bytes(vectors_by_id["nooploop_example_tofsensem_frame0_16px"])
    tof = vector_bytes(vectors_by_id["nooploop_tofsense_frame0"])
    assert len(tof_m) == 112 and len(tof) == 16
    res = decode_stream(tof_m * 5 + tof * 3, chunk_size=7)
    s = res.stats
    assert res.frames == []
    assert s.unsupported_by_type == {"TOFSENSE_M_FRAME0": 5, "TOFSENSE_FRAME0": 3}
    assert s.unsupported_frames == 8 and s.unsupported_bytes == 5 * 112 + 3 * 16
    assert s.failed_checks == 0 and s.bytes_skipped == s.bytes_in  # nothing inside them taken for a frame


def test_iot_frames_are_counted_between_linktrack_frames() -> None:
    iot = iot_frame([b"hi", b"", bytes(15)])
    node = NodeFrame3.from_ranges(1, [0, 1], [2.5, 3.5], 10, 20).encode()
    data = node + iot + node + iot + POOL[4]
    whole = decode_stream(data)
    assert whole.stats.unsupported_by_type == {"IOT_FRAME0": 2}
    assert [f.encode() for f in whole.frames] == [node, node, POOL[4]]
    assert whole.offsets == [0, len(node) + len(iot), 2 * (len(node) + len(iot))]
    for chunk in (1, 5, 64):
        res = decode_stream(data, chunk_size=chunk)
        assert res.frames == whole.frames and res.stats == whole.stats


def test_a_foreign_frame_with_a_bad_sum_or_pixel_count_is_not_counted(
    vectors_by_id: dict[str, dict[str, Any]],
) -> None:
    tof_m = bytearray(vector_bytes(vectors_by_id["nooploop_example_tofsensem_frame0_16px"]))
    bad_sum = bytes(tof_m[:-1]) + bytes(((tof_m[-1] + 1) & 0xFF,))
    tof_m[8] = 17  # a pixel count the sensor cannot have
    res = decode_stream(bad_sum + bytes(tof_m))
    assert res.stats.unsupported_by_type == {} and res.stats.failed_checks >= 1 and res.stats.bad_lengths >= 1


@pytest.mark.parametrize(
    ("code", "head", "expected"),
    [
        (0x5700, b"\x57\x00", 16),
        (0x5701, b"\x57\x01" + bytes(6), 0),  # pixel count not there yet
        (0x5701, b"\x57\x01" + bytes(6) + b"\x40", 9 + 6 * 64 + 7),
        (0x5701, b"\x57\x01" + bytes(6) + b"\x20", -1),
        (0x6A00, b"\x6a\x00\x10", 0),
        (0x6A00, b"\x6a\x00\x10\x00", 16),
        (0x6A00, b"\x6a\x00\x05\x00", -1),
    ],
)
def test_foreign_lengths(code: int, head: bytes, expected: int) -> None:
    assert foreign_length(head, 0, FOREIGN_SPECS[code]) == expected


def test_the_summary_line_names_other_products_and_nothing_when_clean() -> None:
    iot = iot_frame([b"hi"])
    node = NodeFrame3.from_ranges(1, [0, 1], [2.5, 3.5], 10, 20).encode()
    assert decode_stream(node + node).stats.anomalies() == ""
    line = decode_stream(node + iot + iot + node).stats.anomalies()
    assert line == "other products' frames IOT_FRAME0 2"
