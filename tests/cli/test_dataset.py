"""``uwbswarm dataset check | info | convert``: exit codes and output, on the shared copy and on bad files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uwbswarm.cli.main import main
from uwbswarm.io import Environment, Flight, ZhangDataset, load_mat, save_mat, write_dataset

ANCHORS_M = np.array(
    [[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0], [0, 0, 7.9], [18, 0, 7.9], [18, 12, 7.9], [0, 12, 7.9]]
)


@pytest.fixture
def small_root(tmp_path: Path) -> Path:
    """A tiny dataset: one flight, three points, two UAVs, two channels."""
    rng = np.random.default_rng(5)
    planned = rng.uniform(1, 7, size=(3, 2, 3))
    ranges = {c: np.linalg.norm(planned[:, :, None] - ANCHORS_M[None, None], axis=-1) for c in (2, 3)}
    flight = Flight.from_si(0, "Flying_test", planned, ranges, {c: planned for c in (2, 3)})
    root = tmp_path / "Data_set"
    write_dataset(root, ZhangDataset({0: Environment.from_si(0, ANCHORS_M, {flight.name: flight})}))
    return root


def test_check_the_shared_copy_finds_nothing(zhang_root: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # the static captures are checked by tests/io/test_zhang_shared.py (and the slow test below)
    assert main(["dataset", "check", str(zhang_root), "--no-static"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("0 problem(s) in 1022 files read (4 flights, 0 static captures)")


@pytest.mark.slow
def test_check_the_whole_shared_copy(zhang_root: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["dataset", "check", str(zhang_root)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("0 problem(s) in 2142 files read (4 flights, 1120 static captures)")


def test_check_lists_every_problem_and_exits_1(small_root: Path, capsys: pytest.CaptureFixture[str]) -> None:
    anchors = small_root / "Environment0/Anchors.mat"
    save_mat(anchors, {"Anchors": load_mat(anchors)["Anchors"].astype(np.float64)})
    (
        small_root / "Raw_data/Environment0/Flying_test/Flying_point2/Position_Label/Position_label_ch3.mat"
    ).unlink()
    assert main(["dataset", "check", str(small_root)]) == 1
    lines = capsys.readouterr().out.splitlines()
    assert lines[-1].startswith("2 problem(s)")
    assert lines[0].startswith("dtype: ") and "variable 'Anchors' is double (3, 8)" in lines[0]
    assert lines[1].startswith("missing-file: ") and "Position_label_ch3.mat: no such file" in lines[1]
    assert main(["dataset", "check", str(small_root), "--format", "json"]) == 1
    report = json.loads(capsys.readouterr().out)
    assert [p["kind"] for p in report["problems"]] == ["dtype", "missing-file"]
    assert report["problems"][0]["path"] == "Environment0/Anchors.mat"


def test_strict_commands_fail_with_one_line(small_root: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (small_root / "Environment0/Anchors.mat").unlink()
    assert main(["dataset", "convert", str(small_root), "-o", str(small_root.parent / "out")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert (
        len(err) == 1
        and err[0].startswith("uwbswarm dataset: error: ")
        and "Anchors.mat: no such file" in err[0]
    )
    assert main(["dataset", "check", str(small_root.parent / "nowhere")]) == 1


def test_info(small_root: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["dataset", "info", str(small_root), "--format", "json"]) == 0
    info = json.loads(capsys.readouterr().out)
    flight = info["environments"][0]["flights"][0]
    assert flight == {
        "name": "Flying_test",
        "planned_points": 3,
        "uavs": 2,
        "measured_points": 3,
        "channels": [2, 3],
        "flight_level_channels": [2, 3],
    }
    assert main(["dataset", "info", str(small_root)]) == 0
    assert "Flying_test: 3 planned points, 2 UAVs, 3 measured points, channels 2,3" in capsys.readouterr().out


def test_convert_the_shared_copy(
    zhang_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "tidy"
    assert main(["dataset", "convert", str(zhang_root), "-o", str(out), "--no-tum", "--no-static"]) == 0
    assert "static rows" in capsys.readouterr().out
    flights = ["Flying_circle", "Flying_climb", "Flying_disperse", "Flying_straight"]
    assert sorted(p.name for p in out.iterdir()) == flights
    ranges = pd.read_csv(out / "Flying_straight" / "ranges.csv")
    assert list(ranges.columns) == ["epoch", "tag_id", "anchor_id", "channel", "range_m"]
    assert [str(t) for t in ranges.dtypes] == ["int64", "int64", "int64", "int64", "float64"]
    assert ranges["epoch"].min() == 1 and ranges["epoch"].max() == 30
    assert ranges["tag_id"].max() == 7 and ranges["anchor_id"].max() == 8
    assert sorted(ranges["channel"].unique()) == [2, 3, 4, 5] and len(ranges) == 30 * 7 * 8 * 4
    fixes = pd.read_csv(out / "Flying_climb" / "authors_fixes.csv")
    assert list(fixes.columns) == ["epoch", "tag_id", "channel", "x", "y", "z"] and len(fixes) == 30 * 7 * 4
    truth = pd.read_csv(out / "Flying_disperse" / "truth.csv")
    assert len(truth) == 210 and not (out / "Flying_disperse" / "ranges.csv").exists()


@pytest.mark.slow
def test_convert_the_shared_static_tests(zhang_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "tidy"
    assert main(["dataset", "convert", str(zhang_root), "-o", str(out)]) == 0
    static = pd.read_csv(out / "static_ranging.csv")
    assert len(static) == 101_303
    assert [str(t) for t in static.dtypes[1:]] == [
        "bool",
        "int64",
        "float64",
        "int64",
        "int64",
        "float64",
        "float64",
    ]
    assert sorted(static["true_m"].unique()) == [3.0, 6.0, 9.0, 12.0, 15.0, 18.0, 21.0, 22.376]
    assert (out / "Flying_straight" / "tum" / "fixes_ch5_uav7.txt").is_file()


def test_real_subprocess(small_root: Path, tmp_path: Path) -> None:
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "uwbswarm.cli.main",
            "-q",
            "dataset",
            "convert",
            str(small_root),
            "-o",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.startswith("wrote ")
    assert (tmp_path / "o" / "Flying_test" / "tum" / "planned_uav2.txt").is_file()
    bad = subprocess.run(
        [sys.executable, "-m", "uwbswarm.cli.main", "dataset", "check"], capture_output=True, text=True
    )
    assert bad.returncode == 2
