"""``uwbswarm solve`` and ``uwbswarm crlb``: in-process runs with exit codes and outputs, one subprocess."""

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
COLUMNS = ["x", "y", "z", "sigma_x", "sigma_y", "sigma_z", "cov_xy", "cov_xz", "cov_yz", "n_ranges", "status"]


@pytest.fixture()
def scene(tmp_path: Path) -> dict[str, object]:
    rng = np.random.default_rng(0)
    truth = rng.uniform([1, 1, 4.0], [17, 11, 4.0], (5, 3, 3))  # 5 epochs, 3 tags at z = 4 m
    d = np.linalg.norm(truth[:, :, None, :] - BOX, axis=-1)
    rows = []
    for n in range(5):
        for k in range(3):
            for m in range(8):
                for ch in (2, 3):
                    if (n, k, m, ch) == (0, 0, 0, 2):
                        continue  # one missing range
                    rows.append((n, 10 + k, m + 1, ch, d[n, k, m]))
    ranges = pd.DataFrame(rows, columns=["epoch", "tag_id", "anchor_id", "channel", "range_m"])
    anchors = pd.DataFrame({"anchor_id": np.arange(1, 9), "x": BOX[:, 0], "y": BOX[:, 1], "z": BOX[:, 2]})
    a_path, r_path = tmp_path / "anchors.csv", tmp_path / "ranges.csv"
    anchors.to_csv(a_path, index=False)
    ranges.to_csv(r_path, index=False)
    return {"anchors": str(a_path), "ranges": str(r_path), "truth": truth, "dir": tmp_path}


def test_solve_fuse(scene: dict[str, object], capsys: pytest.CaptureFixture[str]) -> None:
    out = Path(str(scene["dir"])) / "fixes.csv"
    code = main(
        ["solve", "--anchors", str(scene["anchors"]), "--ranges", str(scene["ranges"]), "-o", str(out)]
    )
    assert code == 0
    assert "wrote 15 estimates" in capsys.readouterr().out
    fixes = pd.read_csv(out)
    assert list(fixes.columns) == ["epoch", "tag_id", *COLUMNS]
    truth = np.asarray(scene["truth"]).reshape(-1, 3)
    np.testing.assert_allclose(fixes[["x", "y", "z"]].to_numpy(), truth, atol=EXACT_M)
    assert fixes["n_ranges"].tolist()[0] == 15 and (fixes["status"] == "OK").all()


@pytest.mark.parametrize("method", ["lls", "anchor-ref", "wls", "gn", "robust"])
def test_solve_each_channel_and_methods(scene: dict[str, object], method: str) -> None:
    out = Path(str(scene["dir"])) / "fixes.parquet"
    argv = [
        "-q",
        "solve",
        "--anchors",
        str(scene["anchors"]),
        "--ranges",
        str(scene["ranges"]),
        "--channels",
        "each",
        "--method",
        method,
        "--sigma",
        "0.05",
        "-o",
        str(out),
        "--format",
        "json",
    ]
    assert main(argv) == 0
    fixes = pd.read_parquet(out)
    assert list(fixes.columns) == ["epoch", "tag_id", "channel", *COLUMNS]
    assert len(fixes) == 30 and sorted(fixes["channel"].unique()) == [2, 3]
    truth = np.repeat(np.asarray(scene["truth"]).reshape(-1, 3), 2, axis=0)
    np.testing.assert_allclose(fixes[["x", "y", "z"]].to_numpy(), truth, atol=EXACT_M)


def test_solve_2d(scene: dict[str, object], capsys: pytest.CaptureFixture[str]) -> None:
    out = Path(str(scene["dir"])) / "fixes2d.csv"
    argv = [
        "solve",
        "--anchors",
        str(scene["anchors"]),
        "--ranges",
        str(scene["ranges"]),
        "--2d",
        "--height",
        "4.0",
        "--method",
        "gn",
        "-o",
        str(out),
        "--format",
        "json",
    ]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["estimates"] == 15 and summary["status"] == {"OK": 15}
    fixes = pd.read_csv(out)
    assert (fixes["z"] == 4.0).all() and (fixes["sigma_z"] == 0.0).all()


def test_solve_errors(scene: dict[str, object], capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    base = [
        "solve",
        "--anchors",
        str(scene["anchors"]),
        "--ranges",
        str(scene["ranges"]),
        "-o",
        str(tmp_path / "f.csv"),
    ]
    assert main([*base, "--2d"]) == 1
    assert "--height" in capsys.readouterr().err
    assert main([*base, "--sigma", "-1"]) == 1
    assert (
        main(
            [
                "solve",
                "--anchors",
                str(tmp_path / "none.csv"),
                "--ranges",
                str(scene["ranges"]),
                "-o",
                str(tmp_path / "f.csv"),
            ]
        )
        == 1
    )
    assert "no such file" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main([*base, "--method", "newton"])
    assert exc.value.code == 2
    # Ranges to an anchor that anchors.csv lacks are an error, not silently dropped.
    short = tmp_path / "seven.csv"
    pd.read_csv(str(scene["anchors"])).iloc[:7].to_csv(short, index=False)
    assert main(["solve", "--anchors", str(short), *base[3:]]) == 1
    err = capsys.readouterr().err
    assert "ranges.csv: anchor_id 8 (30 rows) not in" in err and "seven.csv" in err


def test_crlb_command(scene: dict[str, object], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pts = tmp_path / "points.csv"
    pd.DataFrame({"name": ["a", "b"], "x": [9.0, 1.0], "y": [6.0, 1.0], "z": [4.0, 1.0]}).to_csv(
        pts, index=False
    )
    assert main(["crlb", "--anchors", str(scene["anchors"]), "--points", str(pts), "--format", "json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert (
        rows[0]["name"] == "a" and 0 < rows[0]["rmse_bound"] < 0.2 and rows[1]["peb"] > rows[1]["rmse_bound"]
    )
    assert rows[0]["gdop"] == pytest.approx(rows[0]["pdop"])
    out = tmp_path / "bounds.csv"
    assert (
        main(
            [
                "crlb",
                "--anchors",
                str(scene["anchors"]),
                "--points",
                str(pts),
                "--sigma",
                "0.2",
                "-o",
                str(out),
            ]
        )
        == 0
    )
    table = pd.read_csv(out)
    assert table["rmse_bound"].iloc[0] == pytest.approx(2 * rows[0]["rmse_bound"])
    bad = tmp_path / "bad.csv"
    pd.DataFrame({"x": [1.0], "y": [2.0]}).to_csv(bad, index=False)
    assert main(["crlb", "--anchors", str(scene["anchors"]), "--points", str(bad)]) == 1
    assert "missing column" in capsys.readouterr().err


def test_solve_subprocess(scene: dict[str, object]) -> None:
    out = Path(str(scene["dir"])) / "sub.csv"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "uwbswarm.cli.main",
            "solve",
            "--anchors",
            str(scene["anchors"]),
            "--ranges",
            str(scene["ranges"]),
            "-o",
            str(out),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert len(pd.read_csv(out)) == 15
