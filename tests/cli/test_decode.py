"""``uwbswarm decode``: in-process runs with exit codes and output, one subprocess run."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uwbswarm.cli.main import main
from uwbswarm.io.capture import inter_path
from uwbswarm.protocol import AnchorFrame0, NodeFrame2, NodeFrame3, NodeRange, Role
from uwbswarm.protocol.capture import bytes_to_hex_chars


def _capture(tmp_path: Path) -> Path:
    dis = np.full((2, 8), np.nan)
    dis[0, :4] = [1.0, 2.0, 3.0, 4.0]
    dis[1, 0] = 5.5
    frames = [
        AnchorFrame0.from_ranges(dis, tag_ids=[0, 0xFF], local_time_ms=20 * i).encode() for i in range(3)
    ]
    node = NodeFrame3.from_ranges(2, [0, 1], [1.25, 2.5], local_time_ms=7).encode()
    bad = frames[0][:-1] + b"\x00"
    path = tmp_path / "capture.bin"
    path.write_bytes(b"\x01\x02" + frames[0] + bad + frames[1] + node + frames[2] + frames[0][:100])
    return path


CONTRACT_RSSI = [
    "t", "tag_id", "anchor_id", "range_m", "fp_rssi_db", "rx_rssi_db", "frame_index", "frame_type", "offset"
]  # fmt: skip


def test_text_summary_and_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ranges.csv"
    assert main(["decode", str(_capture(tmp_path)), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "frames         4 (ANCHOR_FRAME0 3, NODE_FRAME3 1)" in text
    assert "bytes skipped  898" in text  # 2 garbage bytes + the 896-byte frame with a bad tail
    assert "failed checks  1" in text and "truncated tail 100 bytes" in text
    assert "(vendor view), tags [0, 2], anchors [0, 1, 2, 3, 4]" in text  # a raw capture: the vendor view
    assert "inter-node     0 rows" in text and not inter_path(out).exists()
    table = pd.read_csv(out)
    assert list(table.columns) == CONTRACT_RSSI  # exactly the range contract
    assert len(table) == 3 * 4 + 2  # vendor view: block 1 (id 0xFF) dropped
    anchor = table[table["frame_type"] == "ANCHOR_FRAME0"]
    assert anchor["anchor_id"].tolist() == [1, 2, 3, 4] * 3  # A0..A3 are anchors 1..4
    assert anchor["t"].tolist() == [0.0] * 4 + [0.02] * 4 + [0.04] * 4  # the frames' local_time
    node = table[table["frame_type"] == "NODE_FRAME3"]
    assert node[["tag_id", "anchor_id", "range_m"]].values.tolist() == [[2, 0, 1.25], [2, 1, 2.5]]


def test_json_positional_view(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["decode", str(_capture(tmp_path)), "--format", "json", "--view", "positional"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames_by_type"] == {"ANCHOR_FRAME0": 3, "NODE_FRAME3": 1}
    assert summary["view"] == "positional"
    assert summary["ranges"] == 3 * 5 + 2 and summary["tags"] == [1, 2]  # blocks 0, 1 -> tags 1, 2
    assert summary["failed_checks"] == 1 and summary["truncated_tail_bytes"] == 100


def test_zhang_style_hex_capture_is_seven_uavs_by_default(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Id bytes as in the dataset's circle flight (0/1, 0xFF in block 5): 7 tags by position, by default."""
    import scipy.io

    rng = np.random.default_rng(3)
    hover = rng.uniform(1, 20, (7, 8))  # the UAVs hover: the frames pass the plausibility checks
    frames = [
        AnchorFrame0.from_ranges(
            hover + rng.normal(0, 0.02, (7, 8)), tag_ids=[0, 0, 1, 0, 1, 0xFF, 1], local_time_ms=20 * i
        )
        for i in range(3)
    ]
    mat = tmp_path / "data_hex_orgin_ch2.mat"
    scipy.io.savemat(mat, {"data_hex_orgin_ch2": bytes_to_hex_chars(b"".join(f.encode() for f in frames))})
    out = tmp_path / "r.csv"
    assert main(["decode", str(mat), "-o", str(out), "--channel", "2"]) == 0
    assert "(positional view), tags [1, 2, 3, 4, 5, 6, 7], anchors [1, 2, 3, 4, 5, 6, 7, 8]" in (
        capsys.readouterr().out
    )
    table = pd.read_csv(out)
    assert list(table.columns) == [
        "t", "tag_id", "anchor_id", "range_m", "channel", "frame_index", "frame_type", "offset"
    ]  # fmt: skip
    assert len(table) == 3 * 7 * 8 and (table["channel"] == 2).all()
    assert main(["decode", str(mat), "--view", "vendor", "--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out)["tags"] == [0, 1]


def test_inter_node_ranges_go_beside_the_output(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    frame = NodeFrame2.from_ranges(4, [0, 1], [3.0, 4.0], local_time_ms=1000)
    peer = NodeRange(Role.TAG, 7, 2.5, -80.0, -78.0, frame.nodes[0].reserved)
    path = tmp_path / "nodes.bin"
    path.write_bytes(dataclasses.replace(frame, nodes=(*frame.nodes, peer)).encode())
    out = tmp_path / "r.parquet"
    assert main(["decode", str(path), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert (
        "inter-node     1 rows" in text and f"written        {out} and {tmp_path / 'r.inter.parquet'}" in text
    )
    inter = pd.read_parquet(tmp_path / "r.inter.parquet")
    assert list(inter.columns) == [
        "t", "node_a", "node_b", "range_m", "fp_rssi_db", "rx_rssi_db", "frame_index", "frame_type", "offset"
    ]  # fmt: skip
    assert inter[["t", "node_a", "node_b", "range_m"]].values.tolist() == [[1.0, 4, 7, 2.5]]
    assert pd.read_parquet(out)["anchor_id"].tolist() == [0, 1]


def test_hex_mat_capture_with_parquet_output(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import scipy.io

    mat = tmp_path / "data_hex1.mat"
    scipy.io.savemat(mat, {"data_hex": bytes_to_hex_chars(_capture(tmp_path).read_bytes())})
    out = tmp_path / "r.parquet"
    assert main(["decode", str(mat), "-o", str(out), "--variable", "data_hex"]) == 0
    assert len(pd.read_parquet(out)) == 17  # a hex .mat: the positional view, block 1 (id 0xFF) kept
    assert "written" in capsys.readouterr().out


def test_truncated_capture_is_one_line_and_exit_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "cut.bin"
    path.write_bytes(_capture(tmp_path).read_bytes()[2:600])
    assert main(["decode", str(path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cut.bin: no complete NLink frame in 598 bytes" in err[0]


def test_bad_path_is_one_line_and_exit_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["decode", str(tmp_path / "missing.bin")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing.bin: no such capture file" in err[0]


def test_bad_variable_is_exit_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import scipy.io

    mat = tmp_path / "x.mat"
    scipy.io.savemat(mat, {"data_hex": bytes_to_hex_chars(b"\x55")})
    assert main(["decode", str(mat), "--variable", "nope"]) == 1
    assert "no variable 'nope'" in capsys.readouterr().err


def test_bad_view_is_usage_error(tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["decode", str(_capture(tmp_path)), "--view", "sideways"])
    assert exc.value.code == 2


def test_subprocess_run(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "uwbswarm.cli.main", "decode", str(_capture(tmp_path)), "--format", "json"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert json.loads(proc.stdout)["frames"] == 4


def test_frames_of_other_products_are_named_not_reported_as_nothing(
    nlink_vectors: list[dict[str, object]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    by_id = {v["id"]: v for v in nlink_vectors}
    tof_m = bytes.fromhex(str(by_id["nooploop_example_tofsensem_frame0_16px"]["hex"]).replace(" ", ""))
    capture = tmp_path / "tofsense.bin"
    capture.write_bytes(tof_m * 4)
    main(["decode", str(capture)])
    out, err = capsys.readouterr()
    text = out + err
    assert "TOFSENSE_M_FRAME0 4" in text, text


@pytest.mark.parametrize(
    ("head", "name", "said"),
    [
        (b"#ROSBAG V2.0\n", "run.bag", "a ROS 1 bag, not a capture of NLink frames"),
        (b"SQLite format 3\x00", "run_0.db3", "SQLite storage (a ROS 2 bag's?)"),
        (b"\x89MCAP0\r\n", "run_0.mcap", "MCAP storage"),
        (b"t,tag_id,anchor_id,range_m\n", "ranges.csv", "a table, not a capture"),
    ],
)
def test_files_that_are_no_capture_are_named_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], head: bytes, name: str, said: str
) -> None:
    path = tmp_path / name
    path.write_bytes(head + bytes(5000))
    live = [] if name.endswith(".bag") else [["live", f"replay:{path}"]]  # live reads a .bag as a bag
    for argv in (["decode", str(path), "-o", str(tmp_path / "o.csv")], *live):
        assert main(argv) == 1
        err = capsys.readouterr().err
        assert said in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o.csv").exists()


def test_a_file_of_chance_frames_is_not_a_capture(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A few frames that happen to pass their checks amid megabytes of other bytes (a stream read at the
    wrong baud rate, a file of another kind) would give phantom tags: refused, saying why."""
    frame = AnchorFrame0.from_ranges(np.full((1, 8), 3.0)).encode()
    rng = np.random.default_rng(0)
    noise = (
        rng.integers(0, 256, 200_000, dtype=np.uint8).tobytes().replace(b"\x55", b"\x54")
    )  # no frame header
    path = tmp_path / "noise.bin"
    path.write_bytes(noise[:100_000] + frame + noise[100_000:])
    assert main(["decode", str(path), "-o", str(tmp_path / "o.csv")]) == 1
    err = capsys.readouterr().err
    assert "not a capture of NLink frames: 1 frames make" in err and "wrong baud rate" in err
    assert main(["live", f"replay:{path}"]) == 1
    assert "not a capture of NLink frames" in capsys.readouterr().err
