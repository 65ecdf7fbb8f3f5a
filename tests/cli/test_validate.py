"""``uwbswarm validate`` on the shared copy of the Zhang 2025 dataset (skips when it is absent)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from uwbswarm.analysis.validate import PUBLISHED_LS
from uwbswarm.cli.main import main

#: The authors' LS figures are quoted to the millimetre.
PUBLISHED_TOL_M = 1e-3


def test_validate_reproduces_authors_ls(
    zhang_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "report"
    code = main(
        ["-q", "validate", str(zhang_root), "-o", str(out), "--method", "anchor-ref", "--format", "json"]
    )
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    rows = {r["flight"]: r for r in doc["summary"]}
    assert set(rows) >= {"straight", "climb"}
    for flight, key in (("straight", "Flying_straight"), ("climb", "Flying_climb")):
        assert rows[flight]["our LS mean (m)"] == pytest.approx(PUBLISHED_LS[key][0], abs=PUBLISHED_TOL_M)
        assert rows[flight]["published LS mean (m)"] == PUBLISHED_LS[key][0]
        # the fixes stored in the dataset score the same
        assert rows[flight]["stored fixes mean (m)"] == pytest.approx(
            PUBLISHED_LS[key][0], abs=PUBLISHED_TOL_M
        )
    assert rows["straight"]["our LS median (m)"] == pytest.approx(1.419, abs=PUBLISHED_TOL_M)
    assert rows["climb"]["our LS median (m)"] == pytest.approx(0.949, abs=PUBLISHED_TOL_M)
    # the report: index, summary, static-test figures
    assert (out / "index.html").stat().st_size > 1000
    for name in ("range_error_hist.png", "range_error_vs_distance.png", "cdf_straight.png", "crlb_climb.png"):
        assert (out / name).stat().st_size > 5000, name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["results"]["ranging"], "static ranging statistics missing"
    assert "Ranging error" in (out / "index.html").read_text()


def test_validate_missing_folder_is_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["-q", "validate", str(tmp_path / "nope"), "-o", str(tmp_path / "r")])
    assert code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "validate: error:" in err[0]


@pytest.mark.slow
def test_validate_all_methods(zhang_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["-q", "validate", str(zhang_root), "-o", str(tmp_path / "r"), "--format", "json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    for row in doc["summary"]:
        assert row["best mean (m)"] < row["our LS mean (m)"]
