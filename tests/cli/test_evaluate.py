"""``uwbswarm evaluate``: in-process runs on small hand-made tables."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uwbswarm.cli.main import main

ATOL_M = 1e-9


def _tables(tmp_path: Path) -> tuple[Path, Path]:
    truth = pd.DataFrame({"epoch": [1, 1, 2, 2], "tag_id": [1, 2, 1, 2], "x": 0.0, "y": 0.0, "z": 0.0})
    # method a: errors (3,4,0) and (0,0,2) at epoch 1, exact at epoch 2; method b only tag 1 (two missing).
    fixes = pd.DataFrame(
        {
            "epoch": [1, 1, 2, 2, 1, 2],
            "tag_id": [1, 2, 1, 2, 1, 1],
            "method": ["a", "a", "a", "a", "b", "b"],
            "x": [3.0, 0.0, 0.0, 0.0, 1.0, 1.0],
            "y": [4.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            "z": [0.0, 2.0, 0.0, 0.0, 0.0, 0.0],
        }
    )
    tp, fp = tmp_path / "truth.csv", tmp_path / "fixes.csv"
    truth.to_csv(tp, index=False)
    fixes.to_csv(fp, index=False)
    return fp, tp


def test_evaluate_json_values(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fp, tp = _tables(tmp_path)
    code = main(["evaluate", "--fixes", str(fp), "--truth", str(tp), "--format", "json"])
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    a, b = doc["groups"]
    assert a["group"] == {"method": "a"}
    assert a["3d"]["mean"] == pytest.approx((5.0 + 2.0) / 4.0, abs=ATOL_M)
    assert a["authors"]["mean"] == pytest.approx(7.0 / 4.0 / np.sqrt(3.0), abs=ATOL_M)
    assert a["z"]["max"] == pytest.approx(2.0)
    assert b["3d"]["count"] == 2 and b["3d"]["n_missing"] == 2


def test_evaluate_text_and_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fp, tp = _tables(tmp_path)
    out = tmp_path / "rep"
    code = main(["evaluate", "--fixes", str(fp), "--truth", str(tp), "--metric", "xy", "-o", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    assert "xy mean (m)" in text and "CEP95 (m)" in text
    assert (out / "index.html").stat().st_size > 0
    assert (out / "cdf_xy.png").stat().st_size > 1000
    assert json.loads((out / "summary.json").read_text())["summary"][0]["method"] == "a"


def test_fix_without_truth_is_an_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fp, tp = _tables(tmp_path)
    pd.DataFrame({"epoch": [1], "tag_id": [1], "x": 0.0, "y": 0.0, "z": 0.0}).to_csv(tp, index=False)
    assert main(["evaluate", "--fixes", str(fp), "--truth", str(tp)]) == 1
    assert "have no truth row" in capsys.readouterr().err


def test_duplicate_truth_rows_are_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fp, tp = _tables(tmp_path)
    truth = pd.read_csv(tp)
    pd.concat([truth, truth.iloc[[0]]]).to_csv(tp, index=False)
    assert main(["evaluate", "--fixes", str(fp), "--truth", str(tp)]) == 1
    row = truth.iloc[0]
    err = capsys.readouterr().err
    assert (
        f"{tp}: 2 rows share their (epoch, tag_id" in err
        and f"epoch={int(row['epoch'])} tag_id={int(row['tag_id'])}" in err
    )


def test_missing_file_and_bad_metric(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fp, _ = _tables(tmp_path)
    assert main(["evaluate", "--fixes", str(fp), "--truth", str(tmp_path / "nope.csv")]) == 1
    assert "no such file" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--fixes", str(fp), "--truth", str(fp), "--metric", "rmse"])
    assert exc.value.code == 2


def test_truth_with_channel_is_matched_per_channel(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Same epoch and tag, two channels measured at different true positions: each fix is exact on its own.
    truth = pd.DataFrame(
        {"epoch": [1, 1], "tag_id": [1, 1], "channel": [2, 3], "x": [0.0, 1.0], "y": 0.0, "z": 0.0}
    )
    fixes = pd.DataFrame(
        {"epoch": [1, 1], "tag_id": [1, 1], "channel": [2, 3], "x": [0.0, 1.0], "y": 0.0, "z": 0.0}
    )
    tp, fp = tmp_path / "t.csv", tmp_path / "f.csv"
    truth.to_csv(tp, index=False)
    fixes.to_csv(fp, index=False)
    assert main(["evaluate", "--fixes", str(fp), "--truth", str(tp), "--format", "json"]) == 0
    groups = json.loads(capsys.readouterr().out)["groups"]
    assert [g["group"] for g in groups] == [{"channel": 2}, {"channel": 3}]
    assert all(g["3d"]["max"] == 0.0 and g["3d"]["n_missing"] == 0 for g in groups)
