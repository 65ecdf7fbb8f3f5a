"""``uwbswarm evaluate --formation``: formation keeping of fixes against the planned formation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uwbswarm.cli.main import main

ATOL_M = 1e-9


def _tables(tmp: Path, shift: np.ndarray) -> tuple[Path, Path]:
    """Three UAVs on a line 2 m apart, 4 epochs; the fixes are the plan moved rigidly by ``shift``."""
    rows_t, rows_f = [], []
    for epoch in range(1, 5):
        for tag in (1, 2, 3):
            p = np.array([2.0 * tag + epoch, 5.0, 3.0])
            q = p + shift
            rows_t.append({"epoch": epoch, "tag_id": tag, "x": p[0], "y": p[1], "z": p[2]})
            rows_f.append({"epoch": epoch, "tag_id": tag, "x": q[0], "y": q[1], "z": q[2]})
    truth, fixes = tmp / "truth.csv", tmp / "fixes.csv"
    pd.DataFrame(rows_t).to_csv(truth, index=False)
    pd.DataFrame(rows_f).to_csv(fixes, index=False)
    return fixes, truth


def test_rigid_shift_keeps_the_shape(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fixes, truth = _tables(tmp_path, np.array([0.3, 0.4, 0.0]))
    args = ["evaluate", "--fixes", str(fixes), "--truth", str(truth), "--formation", "--format", "json"]
    assert main(args) == 0
    (row,) = json.loads(capsys.readouterr().out)["formation"]
    assert row["epochs"] == 4
    assert row["distance RMSE (m)"] == pytest.approx(0.0, abs=ATOL_M)
    assert row["shape error (m)"] == pytest.approx(0.0, abs=1e-6)
    assert row["centroid error (m)"] == pytest.approx(0.5, abs=ATOL_M)  # |(0.3, 0.4, 0)|
    assert row["min separation (m)"] == pytest.approx(2.0, abs=ATOL_M)
    assert row["pairs < 0.5 m"] == 0
    assert row["shape within 0.5 m (%)"] == pytest.approx(100.0)


def test_near_collision_is_counted(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fixes, truth = _tables(tmp_path, np.zeros(3))
    f = pd.read_csv(fixes)
    f.loc[(f["epoch"] == 2) & (f["tag_id"] == 2), "x"] -= 1.8  # 0.2 m from tag 1 at epoch 2
    f.to_csv(fixes, index=False)
    assert main(["evaluate", "--fixes", str(fixes), "--truth", str(truth), "--formation"]) == 0
    out = capsys.readouterr().out
    assert "Formation keeping" in out
    assert (
        main(["evaluate", "--fixes", str(fixes), "--truth", str(truth), "--formation", "--format", "json"])
        == 0
    )
    (row,) = json.loads(capsys.readouterr().out)["formation"]
    assert row["pairs < 0.5 m"] == 1
    assert row["min separation (m)"] == pytest.approx(0.2, abs=1e-9)


def test_unknown_group_column_is_an_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fixes, truth = _tables(tmp_path, np.zeros(3))
    code = main(
        ["evaluate", "--fixes", str(fixes), "--truth", str(truth), "--formation", "--group-by", "squadron"]
    )
    assert code == 1
    assert "squadron" in capsys.readouterr().err
