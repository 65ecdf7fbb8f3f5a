"""Hardening (issue 16), bad inputs through the CLI: one error line naming file, field and value, or a count.

The cases the issue lists for ``solve`` (ranges beyond the plausible maximum, duplicates, fractional keys,
inf and negative ranges, an anchor at 1e300), ``crlb`` (NaN and 1e300 points), ``evaluate`` (inf and NaN in
the truth), ``decode`` and ``dataset check | convert`` (a damaged compressed .mat, NaN and 1e12 positions).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from uwbswarm.cli.main import main
from uwbswarm.io import Environment, Flight, ZhangDataset, load_mat, save_mat, write_dataset
from uwbswarm.protocol import AnchorFrame0
from uwbswarm.protocol.capture import bytes_to_hex_chars

ANCHORS = pd.DataFrame(
    {"anchor_id": [1, 2, 3, 4, 5], "x": [0, 10, 10, 0, 5], "y": [0, 0, 10, 10, 5], "z": [0, 0, 3, 3, 6]}
)
TAG_M = np.array([4.0, 5.0, 1.0])


def _one_line(capsys: pytest.CaptureFixture[str], command: str, *words: str) -> None:
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"uwbswarm {command}: error: "), err
    for w in words:
        assert w in lines[0], lines[0]


@pytest.fixture
def scene(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> pd.DataFrame:
    """anchors.csv in the working folder; returns a clean range table of 3 epochs (not written)."""
    monkeypatch.chdir(tmp_path)
    ANCHORS.to_csv("anchors.csv", index=False)
    d = np.linalg.norm(ANCHORS[["x", "y", "z"]].to_numpy(float) - TAG_M, axis=1)
    return pd.DataFrame(
        [
            {"epoch": e, "tag_id": 1, "anchor_id": int(a), "range_m": float(r)}
            for e in range(3)
            for a, r in zip(ANCHORS["anchor_id"], d, strict=True)
        ]
    )


def _solve(
    capsys: pytest.CaptureFixture[str], ranges: pd.DataFrame, *extra: str
) -> tuple[int, dict[str, Any]]:
    ranges.to_csv("r.csv", index=False)
    argv = ["solve", "--anchors", "anchors.csv", "--ranges", "r.csv", "-o", "o.csv", "--format", "json"]
    code = main([*argv, *extra])
    return code, json.loads(capsys.readouterr().out) if code == 0 else {}  # stderr kept for _one_line


def test_solve_counts_implausible_inf_and_negative_ranges(
    scene: pd.DataFrame, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = scene.copy()
    bad.loc[0, "range_m"] = 1e12
    bad.loc[6, "range_m"] = np.inf
    bad.loc[7, "range_m"] = -3.0
    code, summary = _solve(capsys, bad)
    assert code == 0
    counts = summary["inputs"]
    beyond = [k for k in counts if k.startswith("ranges beyond the plausible maximum")]
    assert len(beyond) == 1 and counts[beyond[0]] == 1
    assert counts["invalid ranges (NaN, inf, <= 0; not used)"] == 2
    fixes = pd.read_csv("o.csv")
    assert np.nanmax(np.abs(fixes[["x", "y", "z"]].to_numpy() - TAG_M)) < 1.0  # no fix 7e11 m away
    code, summary = _solve(capsys, bad, "--max-range", "1e13")  # the option moves the maximum
    assert code == 0 and not [k for k in summary["inputs"] if k.startswith("ranges beyond")]


def test_solve_refuses_ranges_in_centimetres(scene: pd.DataFrame, capsys: pytest.CaptureFixture[str]) -> None:
    """Most ranges beyond the plausible maximum are a unit slip, not gross ranges: one line with the units
    hint, nothing written (the Zhang straight flight in cm wrote 35 rows of TOO_FEW_RANGES and SINGULAR,
    6694 of its 6720 ranges counted beyond the maximum, exit 0). A few gross ranges stay counted (above)."""
    code, _ = _solve(capsys, scene.assign(range_m=100 * scene["range_m"]))  # 12 of the 15 beyond 514 m
    assert code == 1
    beyond = "r.csv: 12 of 15 ranges lie beyond the plausible maximum 514 m"
    hint = "ranges in cm or mm, against anchors in m?): state both in metres"
    _one_line(capsys, "solve", beyond, "anchors.csv", hint)
    assert not Path("o.csv").exists()


def test_solve_and_calibrate_refuse_times_in_milliseconds(
    scene: pd.DataFrame, capsys: pytest.CaptureFixture[str]
) -> None:
    """Times in ms read as seconds put a 20 Hz link's ranges 50 "s" apart: solve wrote an output rate of
    0.02 Hz (in ns, 3e-8 Hz) and exit 0, the smoother 3 OK rows of 954. One line naming the file, the
    column and the period, nothing written; stated --rate and --max-age are the user's timing."""
    t = np.repeat(np.arange(40) * 50.0, len(ANCHORS))  # 20 Hz in ms
    timed = pd.concat([scene.iloc[:5]] * 40, ignore_index=True).drop(columns="epoch").assign(t=t)
    code, _ = _solve(capsys, timed)
    assert code == 1
    _one_line(capsys, "solve", "r.csv: column 't'", "median 50 s apart", "t in ms, us or ns")
    assert not Path("o.csv").exists()
    assert _solve(capsys, timed, "--rate", "0.02", "--max-age", "75")[0] == 0
    argv = [
        "calibrate",
        "--anchors",
        "anchors.csv",
        "--ranges",
        "r.csv",
        "-o",
        "a.csv",
        "--biases-out",
        "b.csv",
    ]
    assert main(argv) == 1
    _one_line(capsys, "calibrate", "r.csv: column 't'", "give --knot-period")
    assert not Path("a.csv").exists() and not Path("b.csv").exists()
    assert _solve(capsys, timed.assign(t=timed["t"] / 1e3))[0] == 0  # in seconds


def test_solve_duplicates(scene: pd.DataFrame, capsys: pytest.CaptureFixture[str]) -> None:
    code, summary = _solve(capsys, pd.concat([scene, scene.iloc[[3]]]))
    assert code == 0 and summary["inputs"]["duplicate rows merged"] == 1
    conflict = pd.concat([scene, scene.iloc[[3]].assign(range_m=60.0)])
    assert _solve(capsys, conflict)[0] == 1
    _one_line(capsys, "solve", "r.csv", "duplicate measurement epoch=0, tag_id=1, anchor_id=4")


def test_solve_names_an_empty_inter_table_and_anchors_without_ranges(
    scene: pd.DataFrame, capsys: pytest.CaptureFixture[str]
) -> None:
    pd.DataFrame(columns=["epoch", "node_a", "node_b", "range_m"]).to_csv("inter.csv", index=False)
    assert main(["solve", "--anchors", "anchors.csv", "--inter-ranges", "inter.csv", "-o", "o.csv"]) == 1
    _one_line(capsys, "solve", "inter.csv: no ranges (the table holds no rows)")
    # An anchor no tag ranges (a mistyped id, out of reach) is said.
    code, summary = _solve(capsys, scene[scene["anchor_id"] != 5])
    assert code == 0
    assert any("anchors 5 of anchors.csv have no ranges to a tag" in n for n in summary["notes"])


@pytest.mark.parametrize(("column", "value"), [("epoch", 1.5), ("tag_id", 1.7), ("anchor_id", 1.5)])
def test_solve_fractional_keys_are_errors(
    scene: pd.DataFrame, capsys: pytest.CaptureFixture[str], column: str, value: float
) -> None:
    bad = scene.astype({column: float})
    bad.loc[2, column] = value
    assert _solve(capsys, bad)[0] == 1
    _one_line(capsys, "solve", "r.csv", f"column {column!r} must hold whole numbers", str(value))


def test_solve_anchor_at_1e300_is_an_input_error(
    scene: pd.DataFrame, capsys: pytest.CaptureFixture[str]
) -> None:
    ANCHORS.assign(x=[0, 10, 10, 0, 1e300]).to_csv("anchors.csv", index=False)
    assert _solve(capsys, scene)[0] == 1
    _one_line(capsys, "solve", "anchors.csv", "anchor_id 5", "1e+07 m")


@pytest.mark.parametrize("value", [np.nan, 1e300, -np.inf])
def test_crlb_rejects_non_finite_and_far_points(
    scene: pd.DataFrame, capsys: pytest.CaptureFixture[str], value: float
) -> None:
    pd.DataFrame({"x": [5.0, value], "y": [5.0, 5.0], "z": [1.0, 1.0]}).to_csv("p.csv", index=False)
    assert main(["crlb", "--anchors", "anchors.csv", "--points", "p.csv", "-o", "b.csv"]) == 1
    _one_line(capsys, "crlb", "p.csv", "row 1", "finite metres")
    assert not Path("b.csv").exists()


@pytest.mark.parametrize("table", ["truth", "fixes"])
@pytest.mark.parametrize("key", ["epoch", "t"])
def test_evaluate_treats_inf_and_nan_alike(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], key: str, table: str
) -> None:
    monkeypatch.chdir(tmp_path)
    n = 6
    keys = np.arange(n) if key == "epoch" else np.arange(n) * 0.1
    fixes = pd.DataFrame({key: keys, "tag_id": 1, "x": np.arange(n, dtype=float), "y": 0.0, "z": 0.0})
    truth = fixes.assign(x=fixes["x"] + 0.1)
    results = []
    for value in (np.nan, np.inf, -np.inf):
        bad = (truth if table == "truth" else fixes).copy()
        bad.loc[2, "x"] = value
        (bad if table == "fixes" else fixes).to_csv("f.csv", index=False)
        (bad if table == "truth" else truth).to_csv("t.csv", index=False)
        assert main(["evaluate", "--fixes", "f.csv", "--truth", "t.csv", "--format", "json"]) == 0
        results.append(capsys.readouterr().out)
    assert results[0] == results[1] == results[2]
    # a missing fix (a missing epoch truth) is counted; a missing 't' truth sample is interpolated across
    assert ('"n_missing": 1' in results[0]) is not (key == "t" and table == "truth")


def test_evaluate_help_says_so(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["evaluate", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "NaN or infinite x, y or z is a missing truth sample (NaN and inf alike)" in text


def test_decode_of_a_damaged_mat_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    frames = b"".join(AnchorFrame0.from_ranges([[1.0, 2.0] + [np.nan] * 6]).encode() for _ in range(40))
    path = save_mat(tmp_path / "cap.mat", {"data_hex": bytes_to_hex_chars(frames)})
    raw = bytearray(path.read_bytes())
    raw[-200:-194] = b"\xff" * 6
    path.write_bytes(bytes(raw))
    assert main(["decode", str(path), "-o", str(tmp_path / "r.csv")]) == 1
    _one_line(capsys, "decode", "cap.mat", "variable 'data_hex'", "is corrupted")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cap.mat"]


ZHANG_ANCHORS_M = np.array(
    [[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0], [0, 0, 7.9], [18, 0, 7.9], [18, 12, 7.9], [0, 12, 7.9]]
)


@pytest.fixture
def small_root(tmp_path: Path) -> Path:
    """A tiny dataset: one flight, three points, two UAVs, two channels."""
    rng = np.random.default_rng(5)
    planned = rng.uniform(1, 7, size=(3, 2, 3))
    ranges = {c: np.linalg.norm(planned[:, :, None] - ZHANG_ANCHORS_M[None, None], axis=-1) for c in (2, 3)}
    flight = Flight.from_si(0, "Flying_test", planned, ranges, {c: planned for c in (2, 3)})
    root = tmp_path / "Data_set"
    write_dataset(root, ZhangDataset({0: Environment.from_si(0, ZHANG_ANCHORS_M, {flight.name: flight})}))
    return root


@pytest.mark.parametrize("value", [np.nan, 1e12])
def test_dataset_check_and_convert_flag_bad_positions(
    small_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], value: float
) -> None:
    path = small_root / "Environment0/Flying_path/Flying_test/Position_UAV1.mat"
    planned = np.array(load_mat(path)["Position_UAV1"], dtype=np.float64)
    planned[0, 1] = value
    save_mat(path, {"Position_UAV1": planned})
    assert main(["dataset", "check", str(small_root)]) == 1
    out = capsys.readouterr().out
    assert f"value: {path}: variable 'Position_UAV1' holds {value:g} metres at (1, 2)" in out
    assert "1 problem(s)" in out
    assert main(["dataset", "convert", str(small_root), "-o", str(tmp_path / "tidy")]) == 1
    _one_line(capsys, "dataset", "Position_UAV1", "a position must be finite")
    assert not (tmp_path / "tidy").exists()


def test_dataset_check_and_convert_of_a_damaged_mat(
    small_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = small_root / "Environment0/Anchors.mat"
    raw = bytearray(path.read_bytes())
    raw[-12:-6] = b"\xff" * 6
    path.write_bytes(bytes(raw))
    assert main(["dataset", "check", str(small_root)]) == 1
    out = capsys.readouterr().out
    assert "unreadable: " in out and "Anchors.mat" in out and "is corrupted" in out
    assert main(["dataset", "convert", str(small_root), "-o", str(tmp_path / "tidy")]) == 1
    _one_line(capsys, "dataset", "Anchors.mat", "is corrupted")
    assert not (tmp_path / "tidy").exists()
