"""``uwbswarm solve`` on asynchronous ranges (each at its own time): outputs, options and one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uwbswarm.cli.main import main

# Anchors in general position (no four coplanar): track starts are never mirror-ambiguous.
ANCHORS_M = np.array(
    [
        [-0.7, 1.0, 0.6],
        [16.4, -0.1, 0.3],
        [14.5, 10.7, 1.5],
        [0.9, 12.3, 0.0],
        [-0.5, -1.1, 5.6],
        [16.1, 0.9, 7.2],
        [15.0, 13.1, 8.0],
        [-0.4, 10.5, 7.8],
    ]
)
SIGMA_M = 0.05
DURATION_S = 3.0
TAGS = (1, 2)
TRACK_RMSE_M = 0.15
WINDOW_RMSE_M = 0.2
TUM_POS_M = 1e-6
EXACT_S = 1e-9
SUMMARY_KEYS = {"output", "estimates", "method", "asynchronous", "status", "inputs", "notes"}


def _path(t: np.ndarray, k: int) -> np.ndarray:
    """(len(t), 3) loop of tag index k at about 2 m/s."""
    phase = 1.3 * k
    return np.stack(
        [8 + 4 * np.cos(0.5 * t + phase), 6 + 3 * np.sin(0.5 * t + phase), 3 + 0.8 * np.sin(0.3 * t + phase)],
        axis=-1,
    )


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """anchors.csv and ranges.csv: every link at its own 10-40 Hz, jittered, 10 % dropped."""
    rng = np.random.default_rng(77)
    d = tmp_path_factory.mktemp("async")
    parts = []
    for k, tag in enumerate(TAGS):
        for m in range(len(ANCHORS_M)):
            period = 1.0 / rng.uniform(10.0, 40.0)
            n = int(DURATION_S / period)
            t = rng.uniform(0.0, period) + period * np.arange(n) + rng.normal(0.0, 0.1 * period, n)
            t = t[rng.random(n) > 0.1]
            r = np.linalg.norm(_path(t, k) - ANCHORS_M[m], axis=-1) + rng.normal(0.0, SIGMA_M, len(t))
            parts.append(pd.DataFrame({"t": t, "tag_id": tag, "anchor_id": m + 1, "range_m": r}))
    ranges = pd.concat(parts, ignore_index=True).sample(frac=1.0, random_state=rng)
    anchors = pd.DataFrame(
        {"anchor_id": np.arange(1, 9), "x": ANCHORS_M[:, 0], "y": ANCHORS_M[:, 1], "z": ANCHORS_M[:, 2]}
    )
    out = {"anchors": d / "anchors.csv", "ranges": d / "ranges.csv", "dir": d}
    anchors.to_csv(out["anchors"], index=False)
    ranges.to_csv(out["ranges"], index=False)
    return out


def _base(files: dict[str, Path]) -> list[str]:
    return ["solve", "--anchors", str(files["anchors"]), "--ranges", str(files["ranges"])]


def _errors(table: pd.DataFrame) -> np.ndarray:
    """Position error (m) of each row with a position, against the tag's loop at the row's time."""
    table = table[table["x"].notna()]
    truth = np.concatenate(
        [_path(table["t"].to_numpy()[table["tag_id"] == tag], k) for k, tag in enumerate(TAGS)]
    )
    ordered = pd.concat([table[table["tag_id"] == tag] for tag in TAGS])
    return np.linalg.norm(ordered[["x", "y", "z"]].to_numpy() - truth, axis=1)


@pytest.mark.parametrize("track", ["none", "ekf", "smoother"])
def test_solve_asynchronous_csv(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str], track: str
) -> None:
    out = tmp_path / "est.csv"
    assert main([*_base(files), "--track", track, "--sigma", str(SIGMA_M), "-o", str(out)]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""
    table = pd.read_csv(out)
    assert f"wrote {len(table)} estimates" in captured.out
    assert "output rate" in captured.out and "window max age" in captured.out
    assert ("vx" in table.columns) == (track != "none")
    assert list(table.columns[:2]) == ["t", "tag_id"] and set(table["tag_id"]) == set(TAGS)
    ok = table["status"] == "OK"
    assert ok.mean() > 0.95
    rmse = float(np.sqrt(np.mean(_errors(table[ok]) ** 2)))
    assert rmse < (WINDOW_RMSE_M if track == "none" else TRACK_RMSE_M)


def test_solve_ndjson(files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "est.ndjson"
    assert main([*_base(files), "--track", "ekf", "-o", str(out)]) == 0
    assert str(out) in capsys.readouterr().out
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert {r["tag_id"] for r in rows} == set(TAGS)
    assert rows[0]["status"] == "TOO_FEW_RANGES" and rows[0]["x"] is None  # no track at the first range
    assert {"vx", "n_ranges", "sigma_x"} <= set(rows[0])


def _tum_rows(path: Path) -> np.ndarray:
    lines = [line.split() for line in path.read_text().splitlines() if not line.startswith("#")]
    assert lines and all(line[4:] == ["0", "0", "0", "1"] for line in lines)
    return np.array([[float(v) for v in line[:4]] for line in lines])


def test_solve_tum_with_two_tags(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "track.tum"
    csv = tmp_path / "same.csv"
    argv = [*_base(files), "--track", "smoother", "--format", "json"]
    assert main([*argv, "-o", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out)
    expected = [tmp_path / f"track_tag{t}.tum" for t in TAGS]
    assert summary["output"] == [str(p) for p in expected]
    assert not out.exists()
    assert main([*argv, "-o", str(csv)]) == 0
    capsys.readouterr()
    table = pd.read_csv(csv)
    for tag, path in zip(TAGS, expected, strict=True):
        rows = _tum_rows(path)
        mine = table[(table["tag_id"] == tag) & table["x"].notna()]
        assert len(rows) == len(mine)  # rows without a position are left out
        np.testing.assert_allclose(rows[:, 0], mine["t"], atol=EXACT_S)
        np.testing.assert_allclose(rows[:, 1:], mine[["x", "y", "z"]], atol=TUM_POS_M)


def test_solve_tum_folder(files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "tum"
    out = tmp_path / "est.parquet"
    assert (
        main([*_base(files), "--track", "ekf", "-o", str(out), "--tum", str(folder), "--format", "json"]) == 0
    )
    summary = json.loads(capsys.readouterr().out)
    tums = [folder / f"tag{t}.tum" for t in TAGS]
    assert summary["output"] == [str(out), *map(str, tums)]
    table = pd.read_parquet(out)
    for tag, path in zip(TAGS, tums, strict=True):
        mine = table[(table["tag_id"] == tag) & table["x"].notna()]
        np.testing.assert_allclose(_tum_rows(path)[:, 1:], mine[["x", "y", "z"]], atol=TUM_POS_M)


def test_solve_at_times(files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    at = tmp_path / "times.csv"
    pd.DataFrame({"t": [2.0, 0.5, 1.25, 2.0]}).to_csv(at, index=False)  # unsorted, with a repeat
    for track in ("none", "smoother"):
        out = tmp_path / f"at_{track}.csv"
        assert main([*_base(files), "--track", track, "--at", str(at), "-o", str(out)]) == 0
        table = pd.read_csv(out)
        np.testing.assert_array_equal(table["t"].to_numpy(), np.repeat([0.5, 1.25, 2.0], len(TAGS)))
        assert (table["status"] == "OK").all()
        assert _errors(table).max() < 3 * (WINDOW_RMSE_M if track == "none" else TRACK_RMSE_M)
    capsys.readouterr()


def test_solve_rate(files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "rate.csv"
    assert main([*_base(files), "--rate", "4", "-o", str(out)]) == 0
    assert "output rate" not in capsys.readouterr().out
    times = pd.read_csv(out)["t"].unique()
    np.testing.assert_allclose(np.diff(times), 0.25, atol=EXACT_S)
    first = pd.read_csv(files["ranges"])["t"].min()
    assert times[0] == pytest.approx(first, abs=EXACT_S)
    # --window is the same as 1 / --rate.
    out2 = tmp_path / "window.csv"
    assert main([*_base(files), "--window", "0.25", "-o", str(out2)]) == 0
    pd.testing.assert_frame_equal(pd.read_csv(out2), pd.read_csv(out))


def test_solve_x0(files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    t0 = float(pd.read_csv(files["ranges"])["t"].min())
    start = np.stack([_path(np.array([t0]), k)[0] for k in range(len(TAGS))])
    x0 = tmp_path / "start.csv"
    pd.DataFrame({"tag_id": TAGS, "x": start[:, 0], "y": start[:, 1], "z": start[:, 2]}).to_csv(
        x0, index=False
    )
    out = tmp_path / "x0.csv"
    assert main([*_base(files), "--track", "ekf", "--x0", str(x0), "-o", str(out)]) == 0
    capsys.readouterr()
    table = pd.read_csv(out)
    # The tracks exist from the first row on: no row waits for a start fix.
    assert not (table["status"] == "TOO_FEW_RANGES").any()
    first = table[table["t"] == table["t"].min()].sort_values("tag_id")
    # The start is a prior (1 m): the first ranges refine it, by millimetres for these exact starts.
    np.testing.assert_allclose(first[["x", "y", "z"]].to_numpy(), start, atol=0.05)


def test_solve_json_summary(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "est.csv"
    assert main([*_base(files), "--track", "ekf", "-o", str(out), "--format", "json"]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""
    summary = json.loads(captured.out)
    assert set(summary) == SUMMARY_KEYS
    table = pd.read_csv(out)
    assert summary["output"] == [str(out)]
    assert summary["estimates"] == len(table)
    assert summary["method"] == "ekf" and summary["asynchronous"] is True
    assert summary["status"] == table["status"].value_counts().to_dict()
    assert summary["inputs"] == {"ranges": len(pd.read_csv(files["ranges"]))}
    assert any("output rate" in n for n in summary["notes"])


def _one_line_error(code: int, capsys: pytest.CaptureFixture[str], *needles: str) -> None:
    captured = capsys.readouterr()
    assert code == 1
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("uwbswarm solve: error: ")
    for needle in needles:
        assert needle in lines[0]


def test_error_unknown_output_suffix(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main([*_base(files), "-o", str(tmp_path / "est.txt")])
    _one_line_error(code, capsys, "est.txt", "unknown output format '.txt'")
    assert list(tmp_path.iterdir()) == []


def test_error_output_is_a_folder(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "est.csv"
    folder.mkdir()
    _one_line_error(main([*_base(files), "-o", str(folder)]), capsys, "is a folder")
    _one_line_error(main([*_base(files), "-o", str(tmp_path)]), capsys, f"{tmp_path}: is a folder; expected")


def test_error_rate_and_window(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main([*_base(files), "--rate", "4", "--window", "0.25", "-o", str(tmp_path / "e.csv")])
    _one_line_error(code, capsys, "--rate", "--window")
    assert not (tmp_path / "e.csv").exists()


@pytest.mark.parametrize("window", ["inf", "nan", "0"])
def test_error_window_out_of_range_names_window(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str], window: str
) -> None:
    # --window inf was said as "--rate must be a finite number > 0; got 0.0".
    code = main([*_base(files), "--window", window, "-o", str(tmp_path / "e.csv")])
    _one_line_error(code, capsys, f"--window {float(window):g} s; expected a finite number > 0")
    assert not (tmp_path / "e.csv").exists()


def test_error_x0_missing_column(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    x0 = tmp_path / "start.csv"
    pd.DataFrame({"tag_id": [1], "x": [1.0], "y": [2.0]}).to_csv(x0, index=False)
    code = main([*_base(files), "--track", "ekf", "--x0", str(x0), "-o", str(tmp_path / "e.csv")])
    _one_line_error(code, capsys, str(x0), "missing column(s) ['z']")
    assert not (tmp_path / "e.csv").exists()


def test_error_no_ranges(files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["solve", "--anchors", str(files["anchors"]), "-o", str(tmp_path / "e.csv")])
    _one_line_error(code, capsys, "--ranges", "--inter-ranges")


def test_error_flight_on_asynchronous_ranges(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main([*_base(files), "--track", "flight", "-o", str(tmp_path / "e.csv")])
    _one_line_error(code, capsys, "--track flight", "--track smoother")
