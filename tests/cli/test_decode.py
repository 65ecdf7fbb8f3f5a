"""``uwbswarm decode``: in-process runs with exit codes and output, one subprocess run."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uwbswarm.cli.main import main
from uwbswarm.protocol import AnchorFrame0, NodeFrame3
from uwbswarm.protocol.capture import bytes_to_hex_chars


def _capture(tmp_path: Path) -> Path:
    dis = np.full((2, 8), np.nan)
    dis[0, :4] = [1.0, 2.0, 3.0, 4.0]
    dis[1, 0] = 5.5
    frames = [
        AnchorFrame0.from_ranges(dis, tag_ids=[0, 0xFF], system_time_ms=20 * i).encode() for i in range(3)
    ]
    node = NodeFrame3.from_ranges(2, [0, 1], [1.25, 2.5], local_time_ms=7).encode()
    bad = frames[0][:-1] + b"\x00"
    path = tmp_path / "capture.bin"
    path.write_bytes(b"\x01\x02" + frames[0] + bad + frames[1] + node + frames[2] + frames[0][:100])
    return path


def test_text_summary_and_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ranges.csv"
    assert main(["decode", str(_capture(tmp_path)), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "frames         4 (ANCHOR_FRAME0 3, NODE_FRAME3 1)" in text
    assert "bytes skipped  898" in text  # 2 garbage bytes + the 896-byte frame with a bad tail
    assert "failed checks  1" in text and "truncated tail 100 bytes" in text
    table = pd.read_csv(out)
    assert {"frame_index", "time_s", "tag_id", "anchor_id", "range_m", "fp_rssi_db"} <= set(table.columns)
    assert len(table) == 3 * 4 + 2  # vendor view: block 1 (id 0xFF) dropped
    assert table.loc[table["frame_type"] == "NODE_FRAME3", "range_m"].tolist() == [1.25, 2.5]


def test_json_positional_view(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["decode", str(_capture(tmp_path)), "--format", "json", "--view", "positional"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames_by_type"] == {"ANCHOR_FRAME0": 3, "NODE_FRAME3": 1}
    assert summary["ranges"] == 3 * 5 + 2 and summary["tags"] == [0, 1, 2]
    assert summary["failed_checks"] == 1 and summary["truncated_tail_bytes"] == 100


def test_hex_mat_capture_with_parquet_output(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import scipy.io

    mat = tmp_path / "data_hex1.mat"
    scipy.io.savemat(mat, {"data_hex": bytes_to_hex_chars(_capture(tmp_path).read_bytes())})
    out = tmp_path / "r.parquet"
    assert main(["decode", str(mat), "-o", str(out), "--variable", "data_hex"]) == 0
    assert len(pd.read_parquet(out)) == 14
    assert "written" in capsys.readouterr().out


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
