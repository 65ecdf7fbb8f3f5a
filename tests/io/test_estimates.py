"""Estimate writers (io/estimates.py): CSV, Parquet, NDJSON, TUM, check_output and the atomic write."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uwbswarm.errors import ConfigError, DatasetError
from uwbswarm.estimate import Estimates, Status
from uwbswarm.io import estimates as writers
from uwbswarm.io.estimates import check_output, write_estimates, write_tum_folder

# TUM lines carry positions with 6 decimals and times with 9.
TUM_POS_M = 1e-6
TUM_T_S = 1e-9
TAGS = (3, 7)


def _frame(key: str = "t", *, velocities: bool = True, tags: tuple[int, ...] = TAGS) -> pd.DataFrame:
    rng = np.random.default_rng(42)
    n, k = 5, len(tags)
    pos = rng.uniform(-5.0, 20.0, (n, k, 3))
    pos[2, 0] = np.nan  # one row without an estimate
    root = rng.normal(0.0, 0.05, (n, k, 3, 3))
    cov = root @ np.swapaxes(root, -1, -2) + 1e-4 * np.eye(3)
    status = np.zeros((n, k), np.int64)
    status[2, 0] = int(Status.TOO_FEW_RANGES)
    status[4, -1] = int(Status.GATED)
    est = Estimates(
        key,
        1.7e9 + 0.05 * np.arange(n) if key == "t" else np.arange(n, dtype=np.float64),
        np.asarray(tags, dtype=np.int64),
        pos,
        cov,
        rng.integers(0, 9, (n, k)),
        status,
        rng.normal(0.0, 1.0, (n, k, 3)) if velocities else None,
    )
    return est.to_frame()


def _no_part_files(folder: Path) -> bool:
    return not [p for p in folder.rglob("*") if ".part" in p.name]


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
@pytest.mark.parametrize("velocities", [False, True])
def test_table_round_trip(tmp_path: Path, suffix: str, velocities: bool) -> None:
    frame = _frame(velocities=velocities)
    paths = write_estimates(frame, tmp_path / f"est{suffix}")
    assert paths == [tmp_path / f"est{suffix}"]
    back = pd.read_csv(paths[0]) if suffix == ".csv" else pd.read_parquet(paths[0])
    pd.testing.assert_frame_equal(back, frame)
    assert _no_part_files(tmp_path)


def test_epoch_table_round_trip(tmp_path: Path) -> None:
    frame = _frame("epoch")
    (path,) = write_estimates(frame, tmp_path / "deep" / "er" / "est.parquet")  # parents are created
    pd.testing.assert_frame_equal(pd.read_parquet(path), frame)


def test_ndjson_lines_parse_and_nan_is_null(tmp_path: Path) -> None:
    frame = _frame()
    (path,) = write_estimates(frame, tmp_path / "est.ndjson")
    lines = path.read_text().splitlines()
    assert len(lines) == len(frame)
    records = [json.loads(line) for line in lines]  # strict JSON: NaN would not parse as null
    assert list(records[0]) == list(frame.columns)
    missing = records[int(np.flatnonzero(frame["x"].isna())[0])]
    assert missing["x"] is None and missing["y"] is None and missing["status"] == "TOO_FEW_RANGES"
    assert isinstance(records[0]["tag_id"], int) and isinstance(records[0]["n_ranges"], int)
    np.testing.assert_allclose([r["t"] for r in records], frame["t"].to_numpy(), rtol=0, atol=TUM_T_S)
    finite = frame["x"].notna().to_numpy()
    xs = np.array([r["x"] for r, ok in zip(records, finite, strict=True) if ok])
    np.testing.assert_array_equal(xs, frame["x"].to_numpy()[finite])
    assert "NaN" not in path.read_text()
    assert _no_part_files(tmp_path)


def _read_tum(path: Path) -> np.ndarray:
    rows = [line.split() for line in path.read_text().splitlines() if not line.startswith("#")]
    assert all(len(r) == 8 for r in rows)
    assert all(r[4:] == ["0", "0", "0", "1"] for r in rows)  # identity orientation
    return np.array([[float(v) for v in r[:4]] for r in rows])


def _check_tum(path: Path, part: pd.DataFrame) -> None:
    got = _read_tum(path)
    ok = part[["x", "y", "z"]].notna().all(axis=1).to_numpy()
    assert len(got) == int(ok.sum())  # NaN rows are left out
    np.testing.assert_allclose(got[:, 0], part["t"].to_numpy()[ok], rtol=0, atol=TUM_T_S)
    np.testing.assert_allclose(got[:, 1:], part[["x", "y", "z"]].to_numpy()[ok], rtol=0, atol=TUM_POS_M)


def test_tum_one_tag_writes_the_named_file(tmp_path: Path) -> None:
    frame = _frame(tags=(5,))
    paths = write_estimates(frame, tmp_path / "track.tum")
    assert paths == [tmp_path / "track.tum"]
    _check_tum(paths[0], frame)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["track.tum"]


def test_tum_several_tags_write_one_file_per_tag(tmp_path: Path) -> None:
    frame = _frame()
    paths = write_estimates(frame, tmp_path / "track.tum")
    assert paths == [tmp_path / f"track_tag{t}.tum" for t in TAGS]
    assert not (tmp_path / "track.tum").exists()
    for tag, path in zip(TAGS, paths, strict=True):
        _check_tum(path, frame[frame["tag_id"] == tag])
    assert len(_read_tum(paths[0])) == len(frame) // 2 - 1  # tag 3 lost its NaN row
    assert _no_part_files(tmp_path)


def test_tum_labels_run_and_channel(tmp_path: Path) -> None:
    frame = _frame()
    frame.insert(0, "run", "a")
    frame.insert(3, "channel", 2)
    paths = write_estimates(frame, tmp_path / "track.tum")
    assert [p.name for p in paths] == [f"track_runa_ch2_tag{t}.tum" for t in TAGS]


def test_tum_folder(tmp_path: Path) -> None:
    frame = _frame()
    paths = write_tum_folder(frame, tmp_path / "tum")
    assert paths == [tmp_path / "tum" / f"tag{t}.tum" for t in TAGS]
    for tag, path in zip(TAGS, paths, strict=True):
        _check_tum(path, frame[frame["tag_id"] == tag])
    (tmp_path / "file").write_text("x")
    with pytest.raises(ConfigError, match="exists and is not a folder"):
        write_tum_folder(frame, tmp_path / "file")


def test_epoch_keyed_estimates_to_tum_is_an_error(tmp_path: Path) -> None:
    frame = _frame("epoch")
    with pytest.raises(
        DatasetError, match="TUM files need times in seconds; these estimates are keyed by epoch"
    ):
        write_estimates(frame, tmp_path / "track.tum")
    with pytest.raises(DatasetError, match="keyed by epoch"):
        write_tum_folder(frame, tmp_path / "tum")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", ["est.txt", "est", "est.CSV.bak"])
def test_check_output_unknown_suffix(tmp_path: Path, name: str) -> None:
    with pytest.raises(ConfigError, match="unknown output format"):
        check_output(tmp_path / name)


def test_check_output_accepts_known_suffixes_and_new_folders(tmp_path: Path) -> None:
    for suffix in (".csv", ".parquet", ".ndjson", ".tum", ".CSV"):
        assert check_output(tmp_path / "new" / f"est{suffix}") == tmp_path / "new" / f"est{suffix}"
    assert not (tmp_path / "new").exists()  # checking creates nothing


def test_check_output_a_folder(tmp_path: Path) -> None:
    (tmp_path / "est.csv").mkdir()
    with pytest.raises(ConfigError, match="is a folder; expected a file name"):
        check_output(tmp_path / "est.csv")
    # A folder has no suffix: it is named a folder, not an "unknown output format ''".
    with pytest.raises(
        ConfigError, match=r"is a folder; expected a file name ending in \.csv, .*\.db3 or \.mcap\)$"
    ):
        check_output(tmp_path)


def test_check_output_parent_is_a_file(tmp_path: Path) -> None:
    (tmp_path / "plain").write_text("x")
    with pytest.raises(ConfigError, match=r"parent .*plain is not a folder"):
        check_output(tmp_path / "plain" / "est.csv")
    with pytest.raises(ConfigError, match=r"parent .*plain is not a folder"):
        check_output(tmp_path / "plain" / "deeper" / "est.csv")


def test_a_parquet_write_that_fails_leaves_no_file(tmp_path: Path) -> None:
    import pyarrow as pa

    frame = _frame()
    frame["source"] = [1, "a"] * (len(frame) // 2)  # mixed types: pyarrow cannot write the column
    target = tmp_path / "est.parquet"
    with pytest.raises((pa.ArrowInvalid, pa.ArrowTypeError)):
        write_estimates(frame, target)
    assert list(tmp_path.iterdir()) == []


def test_a_failed_write_keeps_the_previous_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "est.csv"
    target.write_text("previous\n")

    def broken(frame: pd.DataFrame, path: Path, **kwargs: object) -> None:
        Path(path).write_text("half a ta")
        raise OSError("disk full")

    monkeypatch.setattr(pd.DataFrame, "to_csv", broken)
    with pytest.raises(ConfigError, match=r"est\.csv: cannot write: disk full"):
        write_estimates(_frame(), target)
    assert target.read_text() == "previous\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["est.csv"]


@pytest.mark.parametrize("suffix", [".ndjson", ".tum"])
def test_a_failed_text_write_leaves_no_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, suffix: str
) -> None:
    real = writers._atomic

    def failing_after_part(path: Path, write):  # type: ignore[no-untyped-def]
        def half(tmp: Path) -> None:
            write(tmp)
            raise OSError("disk full")

        return real(path, half)

    monkeypatch.setattr(writers, "_atomic", failing_after_part)
    with pytest.raises(ConfigError, match="cannot write: disk full"):
        write_estimates(_frame(tags=(5,)), tmp_path / f"est{suffix}")
    assert list(tmp_path.iterdir()) == []
