"""``uwbswarm calibrate``: network, flight and static runs in-process, then ``solve --biases``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uwbswarm.cli.main import main

BOX = np.array(
    [[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0], [0, 0, 7.9], [18, 0, 7.9], [18, 12, 7.9], [0, 12, 7.9]],
    dtype=float,
)
EXACT_M = 1e-6


def test_network_round_trip(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rng = np.random.default_rng(0)
    x = np.c_[rng.uniform(0, 8, (6, 2)), np.zeros(6)]
    a, b = np.triu_indices(6, 1)
    r = np.linalg.norm(x[a] - x[b], axis=1) + 0.3
    pd.DataFrame(
        {"t": np.arange(len(a), dtype=float), "node_a": a + 1, "node_b": b + 1, "range_m": r}
    ).to_csv(tmp_path / "inter.csv", index=False)
    args = ["calibrate", "--inter-ranges", str(tmp_path / "inter.csv"), "--dim", "2", "--delays", "common"]
    out = [*args, "-o", str(tmp_path / "anchors.csv"), "--biases-out", str(tmp_path / "biases.csv")]
    assert main([*out, "--format", "json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["dim"] == 2 and summary["not determined"] == []
    anchors = pd.read_csv(tmp_path / "anchors.csv")
    assert anchors["anchor_id"].tolist() == [1, 2, 3, 4, 5, 6]
    assert {"sigma_x", "sigma_y", "sigma_z"} <= set(anchors.columns)
    d = np.linalg.norm(anchors[["x", "y"]].to_numpy()[a] - anchors[["x", "y"]].to_numpy()[b], axis=1)
    np.testing.assert_allclose(d, r - 0.3, atol=EXACT_M)
    biases = pd.read_csv(tmp_path / "biases.csv")
    np.testing.assert_allclose(biases["bias_m"], 0.15, atol=EXACT_M)
    # The calibrated tables feed solve: a tag at a known place, ranges carrying the anchors' delays and the
    # tag's own, a radio alike (the table's anchors' mean is its prior).
    tag = np.array([3.0, 2.0, 1.5])
    pos = anchors[["x", "y", "z"]].to_numpy()
    rows = [(0, 9, i + 1, float(np.linalg.norm(tag - p)) + 0.15 + 0.15) for i, p in enumerate(pos)]
    pd.DataFrame(rows, columns=["epoch", "tag_id", "anchor_id", "range_m"]).to_csv(
        tmp_path / "r.csv", index=False
    )
    solve = ["solve", "--anchors", str(tmp_path / "anchors.csv"), "--ranges", str(tmp_path / "r.csv")]
    assert (
        main(
            [
                *solve,
                "--biases",
                str(tmp_path / "biases.csv"),
                "--side",
                "above",
                "-o",
                str(tmp_path / "f.csv"),
            ]
        )
        == 0
    )
    fixes = pd.read_csv(tmp_path / "f.csv")
    np.testing.assert_allclose(fixes[["x", "y", "z"]].to_numpy()[0], tag, atol=1e-4)


def test_network_survey_in_millimetres_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A survey in millimetres against inter-node ranges in metres: refused before any work, as solve and
    the flight calibration refuse it (it was aligned onto at RMS 2259 m on TIERS case 4, nodes written at
    x = 2049 with sigma 0.04 m, exit 0)."""
    x = np.c_[np.random.default_rng(0).uniform(0, 8, (6, 2)), np.zeros(6)]
    a, b = np.triu_indices(6, 1)
    r = np.linalg.norm(x[a] - x[b], axis=1)
    pd.DataFrame(
        {"t": np.arange(len(a), dtype=float), "node_a": a + 1, "node_b": b + 1, "range_m": r}
    ).to_csv(tmp_path / "inter.csv", index=False)
    pd.DataFrame({"anchor_id": np.arange(1, 7), "x": 1000 * x[:, 0], "y": 1000 * x[:, 1], "z": 0.0}).to_csv(
        tmp_path / "mm.csv", index=False
    )
    args = ["calibrate", "--inter-ranges", str(tmp_path / "inter.csv"), "--anchors", str(tmp_path / "mm.csv")]
    assert main([*args, "--dim", "2", "-o", str(tmp_path / "c.csv")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"anchors of {tmp_path / 'mm.csv'} are" in err
    assert "(anchors in mm or cm, against ranges in m?)" in err and "x apart: state both in metres" in err
    assert not (tmp_path / "c.csv").exists()


def test_flight_and_static_modes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rng = np.random.default_rng(1)
    pd.DataFrame({"anchor_id": np.arange(1, 9), "x": BOX[:, 0], "y": BOX[:, 1], "z": BOX[:, 2]}).to_csv(
        tmp_path / "anchors.csv", index=False
    )
    rows = []
    for n in range(30):
        for k in range(2):
            p = rng.uniform([2, 2, 1], [16, 10, 7])
            d = np.linalg.norm(p - BOX, axis=1) + 0.2 + rng.normal(0, 0.03, 8)
            rows += [(n, k + 1, m + 1, 2, d[m]) for m in range(8)]
    pd.DataFrame(rows, columns=["epoch", "tag_id", "anchor_id", "channel", "range_m"]).to_csv(
        tmp_path / "flight.csv", index=False
    )
    args = ["calibrate", "--anchors", str(tmp_path / "anchors.csv"), "--ranges", str(tmp_path / "flight.csv")]
    out = ["-o", str(tmp_path / "cal.csv"), "--biases-out", str(tmp_path / "b.csv"), "--prior-sigma", "0.3"]
    assert main([*args, *out]) == 0
    assert "adjusted 8 of 8 anchors and 10 of 10 delays" in capsys.readouterr().out
    b = pd.read_csv(tmp_path / "b.csv")
    assert set(b.columns) >= {"anchor_id", "tag_id", "channel", "bias_m"} and len(b) == 10
    solve = ["solve", "--anchors", str(tmp_path / "cal.csv"), "--biases", str(tmp_path / "b.csv")]
    solve += ["--ranges", str(tmp_path / "flight.csv"), "--channels", "each", "-o", str(tmp_path / "fix.csv")]
    assert main(solve) == 0
    # A survey in millimetres against ranges in metres: refused before any work, as solve refuses it (it
    # was silent, then said after the solve with the tables written).
    mm = pd.read_csv(tmp_path / "anchors.csv").assign(x=lambda f: 1000 * f.x, y=lambda f: 1000 * f.y)
    mm.assign(z=lambda f: 1000 * f.z).to_csv(tmp_path / "mm.csv", index=False)
    capsys.readouterr()
    mm_args = ["calibrate", "--anchors", str(tmp_path / "mm.csv"), "--ranges", str(tmp_path / "flight.csv")]
    assert main([*mm_args, "-o", str(tmp_path / "mm_cal.csv")]) == 1
    assert "(anchors in mm or cm, against ranges in m?)" in capsys.readouterr().err
    assert not (tmp_path / "mm_cal.csv").exists()
    static = pd.DataFrame({"channel": [2] * 50, "true_m": 5.0, "range_m": 5.25 + rng.normal(0, 0.02, 50)})
    static.to_csv(tmp_path / "static.csv", index=False)
    assert (
        main(["calibrate", "--static", str(tmp_path / "static.csv"), "--biases-out", str(tmp_path / "s.csv")])
        == 0
    )
    assert pd.read_csv(tmp_path / "s.csv")["bias_m"].iloc[0] == pytest.approx(0.25, abs=0.01)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["calibrate", "-o", "a.csv"], "exactly one"),
        (["calibrate", "--ranges", "r.csv", "-o", "a.csv"], "surveyed --anchors"),
        (["calibrate", "--inter-ranges", "i.csv"], "nothing to write"),
        (["calibrate", "--static", "s.csv", "-o", "a.csv", "--biases-out", "b.csv"], "only offsets"),
        (
            ["calibrate", "--static", "s.csv", "--biases-out", "b.csv", "--dim", "2"],
            "--dim: options of a network",
        ),
        (["calibrate", "--inter-ranges", "i.csv", "-o", "a.txt"], "unknown table format"),
        # Outputs are checked before any work (the input here is not even a range table).
        (["calibrate", "--inter-ranges", "i.csv", "-o", "a.csv", "--biases-out", "dir.csv"], "is a folder"),
        (["calibrate", "--inter-ranges", "i.csv", "-o", "dir.csv"], "-o dir.csv: is a folder"),
        (["calibrate", "--inter-ranges", "i.csv", "-o", "a.csv", "--biases-out", "a.csv"], "the same file"),
    ],
)
def test_errors_are_one_line_and_exit_1(
    argv: list[str],
    message: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(tmp_path)
    for name in ("r.csv", "i.csv", "s.csv"):
        (tmp_path / name).write_text("x\n1\n")
    (tmp_path / "dir.csv").mkdir()
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "a.csv").exists()


def test_subprocess_run(tmp_path: Path) -> None:
    x = np.array([[0, 0], [4, 0], [1, 3], [5, 4], [2, 6]], dtype=float)
    a, b = np.triu_indices(5, 1)
    r = np.linalg.norm(x[a] - x[b], axis=1) + 0.2
    pd.DataFrame({"epoch": 0, "node_a": a + 1, "node_b": b + 1, "range_m": r}).to_csv(
        tmp_path / "i.csv", index=False
    )
    cmd = [sys.executable, "-m", "uwbswarm.cli.main", "calibrate", "--inter-ranges", str(tmp_path / "i.csv")]
    cmd += ["--dim", "2", "--delays", "common", "-o", str(tmp_path / "a.csv")]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    assert "calibrated 5 of 5 nodes in 2-D" in out.stdout
    assert len(pd.read_csv(tmp_path / "a.csv")) == 5
