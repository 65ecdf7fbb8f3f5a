"""Captures to range tables (``decode_capture``): the contract's columns, the default view by capture kind."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from uwbswarm.errors import ConfigError, DatasetError, FrameError
from uwbswarm.io.capture import decode_capture, inter_path
from uwbswarm.protocol import AnchorFrame0, NodeFrame2, NodeRange, Role
from uwbswarm.protocol.capture import bytes_to_hex_chars
from uwbswarm.protocol.view import View

CONTRACT = ["t", "tag_id", "anchor_id", "range_m", "frame_index", "frame_type", "offset"]
CIRCLE = Path("Raw_data/Environment1/Flying_circle")


def test_synthetic_zhang_flight_capture_is_seven_uavs(synthetic_root: Path) -> None:
    """The flight-level hex file (cumulative over channels 2 and 3: 10 frames) of the synthetic circle
    flight, whose frames carry id bytes 0/1 and 0xFF in block 5 like the real ones."""
    result = decode_capture(synthetic_root / CIRCLE / "Original_data" / "data_hex_orgin_ch3.mat")
    table = result.ranges
    assert result.view is View.POSITIONAL and result.stats.frames == 10
    assert list(table.columns) == CONTRACT and len(result.inter) == 0
    assert sorted(table["tag_id"].unique().tolist()) == list(range(1, 8))
    assert set(table["anchor_id"].unique().tolist()) <= set(range(1, 9))
    assert table["frame_index"].unique().tolist() == list(range(10))
    vendor = decode_capture(
        synthetic_root / CIRCLE / "Original_data" / "data_hex_orgin_ch3.mat", view="vendor"
    )
    assert set(vendor.ranges["tag_id"].unique().tolist()) <= {0, 1}  # the merged UAVs of the old default


def test_synthetic_point_capture_matches_its_range_matrix(synthetic_root: Path) -> None:
    point = synthetic_root / CIRCLE / "Flying_point2"
    result = decode_capture(point / "Original_data" / "data_hex_orgin_ch2.mat")
    dis_cm = scipy.io.loadmat(point / "Distance_Anchor_Label" / "Dis_anchor_label_ch2.mat")[
        "Dis_anchor_label_ch2"
    ]  # (8 anchors, 7 UAVs), cm; 0 = no range
    table = np.zeros((8, 7))
    r = result.ranges
    table[r["anchor_id"] - 1, r["tag_id"] - 1] = r["range_m"] * 100.0
    np.testing.assert_allclose(table, dis_cm, atol=1e-6)


def test_shared_zhang_flight_capture(zhang_root: Path) -> None:
    """The real ch2 flight-level file: 30 frames, UAV1..UAV7, equal to the stacked Distance_anchor_label."""
    flight = zhang_root / "Raw_data" / "Environment0" / "Flying_straight"
    result = decode_capture(flight / "Original_data" / "data_hex_orgin_ch2.mat", channel=2)
    r = result.ranges
    assert list(r.columns) == ["t", "tag_id", "anchor_id", "range_m", "channel", *CONTRACT[4:]]
    assert sorted(r["tag_id"].unique().tolist()) == list(range(1, 8)) and (r["channel"] == 2).all()
    stacked = scipy.io.loadmat(flight / "Distance_Anchor_Label" / "Distance_anchor_label_ch2.mat")[
        "Distance_anchor_label_ch2"
    ]  # (8, 7, 30) cm
    cube = np.zeros((8, 7, 30))
    cube[r["anchor_id"] - 1, r["tag_id"] - 1, r["frame_index"]] = r["range_m"] * 100.0
    np.testing.assert_allclose(cube, stacked, atol=1e-6)


def _raw_capture(tmp_path: Path) -> Path:
    dis = np.full((3, 8), np.nan)
    dis[0, :2] = [1.0, 2.0]
    dis[1, 0] = 9.0  # a block marked 0xFF that still holds a (stale) distance
    dis[2, 7] = 3.5
    anchor = AnchorFrame0.from_ranges(dis, tag_ids=[0, 0xFF, 2], local_time_ms=500).encode()
    node = NodeFrame2.from_ranges(2, [0, 1], [1.25, 2.5], local_time_ms=520)
    peer = NodeRange(Role.TAG, 0, 4.0, -80.0, -78.5, node.nodes[0].reserved)  # a range to tag 0
    node = dataclasses.replace(node, nodes=(*node.nodes, peer))
    path = tmp_path / "capture.bin"
    path.write_bytes(anchor + node.encode())
    return path


def test_raw_capture_reads_the_vendor_view_and_splits_inter_node_ranges(tmp_path: Path) -> None:
    result = decode_capture(_raw_capture(tmp_path))
    r = result.ranges
    assert result.view is View.VENDOR
    assert list(r.columns) == [
        "t",
        "tag_id",
        "anchor_id",
        "range_m",
        "fp_rssi_db",
        "rx_rssi_db",
        *CONTRACT[4:],
    ]
    assert r[["tag_id", "anchor_id"]].values.tolist() == [[0, 1], [0, 2], [2, 8], [2, 0], [2, 1]]
    assert r["t"].tolist() == [0.5, 0.5, 0.5, 0.52, 0.52]
    assert r["frame_type"].astype(str).tolist() == ["ANCHOR_FRAME0"] * 3 + ["NODE_FRAME2"] * 2
    inter = result.inter
    assert list(inter.columns) == [
        "t", "node_a", "node_b", "range_m", "fp_rssi_db", "rx_rssi_db", "frame_index", "frame_type", "offset"
    ]  # fmt: skip
    assert inter[["node_a", "node_b", "range_m", "rx_rssi_db"]].values.tolist() == [[2, 0, 4.0, -78.5]]
    positional = decode_capture(_raw_capture(tmp_path), view="Positional").ranges
    assert positional["tag_id"].tolist()[:4] == [1, 1, 2, 3]  # the 0xFF block is tag 2 by position


def test_inter_path() -> None:
    assert inter_path("out/r.csv") == Path("out/r.inter.csv")
    assert inter_path("r.parquet") == Path("r.inter.parquet")


def test_truncated_and_empty_captures_are_one_line_errors(tmp_path: Path) -> None:
    frame = AnchorFrame0.from_ranges(np.full((1, 8), 2.0)).encode()
    cut = tmp_path / "cut.bin"
    cut.write_bytes(frame[:500])
    with pytest.raises(
        FrameError, match=r"cut.bin: no complete NLink frame in 500 bytes; its last 500"
    ) as exc:
        decode_capture(cut)
    assert "\n" not in str(exc.value)
    mat = tmp_path / "cut.mat"
    scipy.io.savemat(mat, {"data_hex": bytes_to_hex_chars(frame)})
    mat.write_bytes(mat.read_bytes()[:-700])  # a .mat file cut short
    with pytest.raises(DatasetError) as exc_mat:
        decode_capture(mat)
    assert "cut.mat" in str(exc_mat.value) and "\n" not in str(exc_mat.value)


def test_bad_options(tmp_path: Path) -> None:
    path = _raw_capture(tmp_path)
    with pytest.raises(ConfigError, match="unknown view 'sideways'; expected one of positional, vendor"):
        decode_capture(path, view="sideways")
    with pytest.raises(ConfigError, match="channel -1"):
        decode_capture(path, channel=-1)
