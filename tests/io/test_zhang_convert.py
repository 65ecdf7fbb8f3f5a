"""Tidy export: the tables open in pandas with the right columns and dtypes and hold the dataset's values."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from zhang_synthetic import CHANNELS, POINTS, UAVS

from uwbswarm.errors import DatasetError
from uwbswarm.io import RangeTable, ZhangDataset, convert_dataset, read_dataset, read_tum, static_error_table
from uwbswarm.io.zhang.convert import STATIC_COLUMNS

ATOL_M = 1e-9
RANGE_DTYPES = {
    "epoch": "int64",
    "tag_id": "int64",
    "anchor_id": "int64",
    "channel": "int64",
    "range_m": "float64",
}
FIX_DTYPES = {
    "epoch": "int64",
    "tag_id": "int64",
    "channel": "int64",
    "x": "float64",
    "y": "float64",
    "z": "float64",
}
STATIC_DTYPES = {
    "los": "bool",
    "channel": "int64",
    "true_m": "float64",
    "capture": "int64",
    "frame": "int64",
    "range_m": "float64",
    "error_m": "float64",
}


def _dtypes(frame: pd.DataFrame) -> dict[str, str]:
    """Column dtypes; the text column (object or pandas' str dtype, by version) is checked and left out."""
    text = [k for k in frame.columns if k == "environment"]
    for k in text:
        assert pd.api.types.is_string_dtype(frame[k]) or frame[k].dtype == object, frame[k].dtype
    return {k: str(v) for k, v in frame.dtypes.items() if k not in text}


@pytest.mark.parametrize("table_format", ["csv", "parquet"])
def test_export_tables(tmp_path: Path, synthetic_root: Path, table_format: str) -> None:
    ds = read_dataset(synthetic_root)
    report = convert_dataset(ds, tmp_path, table_format=table_format)
    ext = f".{table_format}"
    read = pd.read_csv if table_format == "csv" else pd.read_parquet
    for flight in ds.flights:
        folder = tmp_path / flight.name
        ranges = read(folder / f"ranges{ext}")
        assert list(ranges.columns) == list(RANGE_DTYPES) and _dtypes(ranges) == RANGE_DTYPES
        assert sorted(ranges["channel"].unique()) == list(CHANNELS)
        assert ranges["epoch"].between(1, POINTS).all() and ranges["tag_id"].between(1, UAVS).all()
        assert ranges["anchor_id"].between(1, 8).all()
        n_valid = sum(int(np.isfinite(flight.ranges_m(c)).sum()) for c in CHANNELS)
        assert len(ranges) == n_valid
        table = RangeTable.read(folder / f"ranges{ext}")
        for c in CHANNELS:
            times, _, dense = table.to_array(np.arange(1, 9), channel=c)
            np.testing.assert_array_equal(times, np.arange(1, POINTS + 1))
            np.testing.assert_array_equal(dense, flight.ranges_m(c))
        anchors = read(folder / f"anchors{ext}")
        assert list(anchors.columns) == ["anchor_id", "x", "y", "z"]
        np.testing.assert_allclose(
            anchors[["x", "y", "z"]].to_numpy(), ds.environment_of(flight).anchors.positions
        )
        truth = read(folder / f"truth{ext}")
        assert list(truth.columns) == ["epoch", "tag_id", "x", "y", "z"] and len(truth) == POINTS * UAVS
        assert flight.planned_m is not None
        np.testing.assert_allclose(
            truth[["x", "y", "z"]].to_numpy(), flight.planned_m.reshape(-1, 3), atol=ATOL_M
        )
        fixes = read(folder / f"authors_fixes{ext}")
        assert list(fixes.columns) == list(FIX_DTYPES) and _dtypes(fixes) == FIX_DTYPES
        got = fixes[fixes["channel"] == 2].sort_values(["epoch", "tag_id"])[["x", "y", "z"]].to_numpy()
        np.testing.assert_allclose(got, flight.fixes_m(2).reshape(-1, 3), atol=ATOL_M)
        tum = read_tum(folder / "tum" / "planned_uav3.txt")
        np.testing.assert_allclose(tum.positions, flight.planned_m[:, 2], atol=ATOL_M)
        np.testing.assert_array_equal(tum.timestamps, np.arange(1, POINTS + 1))
        assert (folder / "tum" / "fixes_ch3_uav7.txt").is_file()
    static = read(tmp_path / f"static_ranging{ext}")
    assert list(static.columns) == list(STATIC_COLUMNS) and _dtypes(static) == STATIC_DTYPES
    assert len(static) == report.static_rows == sum(len(s.offsets) for s in ds.static)
    assert set(static["environment"]) == {"Outdoor", "Indoor"}
    np.testing.assert_allclose(static["error_m"], static["range_m"] - static["true_m"], atol=ATOL_M)
    assert report.range_rows == sum(len(read(p)) for p in report.files if p.name == f"ranges{ext}")


def test_flights_without_measurements_get_anchors_and_truth(tmp_path: Path, synthetic: ZhangDataset) -> None:
    from uwbswarm.io import Environment, Flight

    env = synthetic.environments[1]
    flight = env.flights["Flying_circle"]
    bare = Flight(flight.environment, flight.name, flight.planned_m)
    ds = ZhangDataset({1: Environment(1, env.anchors_cm, {bare.name: bare})})
    report = convert_dataset(ds, tmp_path, tum=False)
    assert sorted(p.name for p in report.files) == ["anchors.csv", "truth.csv"]
    assert report.static_rows == 0 and len(static_error_table([])) == 0
    assert _dtypes(static_error_table([])) == STATIC_DTYPES
    assert _dtypes(bare.fixes_table()) == FIX_DTYPES and len(bare.range_table().frame) == 0
    with pytest.raises(DatasetError, match="expected 'csv' or 'parquet'"):
        convert_dataset(ds, tmp_path, table_format="xlsx")
    with pytest.raises(DatasetError, match="no planned trajectory"):
        Flight(0, "F", None).truth_table()
