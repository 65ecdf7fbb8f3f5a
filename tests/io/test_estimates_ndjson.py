"""NDJSON estimates read back: solve's rows and live's fix records, cut-short last lines and bad ones."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uwbswarm.errors import DatasetError
from uwbswarm.io.estimates import write_estimates
from uwbswarm.io.tables import read_table


def test_the_rows_solve_writes_read_back_as_written(tmp_path: Path) -> None:
    frame = pd.DataFrame(
        {
            "t": [0.0, 0.1],
            "tag_id": [1, 1],
            "x": [1.0, np.nan],
            "y": [2.0, 2.5],
            "z": [0.5, 0.5],
            "status": ["OK", "TOO_FEW_RANGES"],
        }
    )
    (path,) = write_estimates(frame, tmp_path / "fixes.ndjson")
    back = read_table(path)
    pd.testing.assert_frame_equal(back, frame)


def test_live_fix_records_are_estimate_rows_at_the_device_time(tmp_path: Path) -> None:
    path = tmp_path / "live.ndjson"
    cov = [0.04, 0.01, 0.0, 0.09, 0.0, 0.16]
    lines = [
        {"type": "anchors", "ids": [1, 2], "positions": [[0, 0, 0], [1, 0, 0]]},
        {"type": "fix", "t": 0.5, "t_device": 100.5, "tag": 7, "x": 1.0, "y": 2.0, "z": 3.0, "vx": 0.1,
         "vy": 0.0, "vz": 0.0, "cov": cov, "n_used": 4, "status": "OK"},
        {"type": "status", "t": 0.6, "state": "running"},
    ]  # fmt: skip
    # A run killed in the middle of its last record.
    path.write_bytes(b"".join(json.dumps(r).encode() + b"\n" for r in lines) + b'{"type": "fix", "t": 0.')
    fixes = read_table(path)
    assert len(fixes) == 1
    row = fixes.iloc[0]
    assert (row["t"], row["tag_id"], row["x"], row["status"]) == (100.5, 7, 1.0, "OK")
    np.testing.assert_allclose(
        row[["sigma_x", "sigma_y", "sigma_z", "cov_xy", "cov_xz", "cov_yz"]].to_numpy(float),
        [0.2, 0.3, 0.4, 0.01, 0, 0],
    )


def test_a_bad_line_names_the_file_and_line(tmp_path: Path) -> None:
    path = tmp_path / "bad.ndjson"
    path.write_text('{"t": 0.0, "tag_id": 1}\nnot json\n{"t": 0.1, "tag_id": 1}\n')
    with pytest.raises(DatasetError, match=r"bad.ndjson: line 2 is not JSON"):
        read_table(path)
    path.write_text('{"type": "status", "t": 0.0}\n')
    with pytest.raises(DatasetError, match="holds no fix records"):
        read_table(path)
