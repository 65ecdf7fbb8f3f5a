"""Tidy tables: RangeTable, anchors, inter-tag ranges and truth as CSV and Parquet."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uwbswarm.errors import DatasetError
from uwbswarm.io.tables import (
    Anchors,
    InterRangeTable,
    RangeTable,
    TruthTable,
    read_anchors,
    read_table,
    write_anchors,
    write_table,
)


def _ranges(rng: np.random.Generator) -> np.ndarray:
    r = rng.uniform(1, 20, size=(5, 3, 8))
    r[rng.random(r.shape) < 0.2] = np.nan
    return r


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_range_table_round_trip(tmp_path: Path, suffix: str) -> None:
    rng = np.random.default_rng(11)
    r = _ranges(rng)
    t = RangeTable.from_array(np.arange(1, 6), [1, 2, 3], np.arange(1, 9), r, channel=3)
    back = RangeTable.read(t.write(tmp_path / f"ranges{suffix}"))
    assert back.channels == [3]
    assert back.time_column == "epoch"
    assert dict(back.frame.dtypes.astype(str)) == {
        "epoch": "int64",
        "tag_id": "int64",
        "anchor_id": "int64",
        "channel": "int64",
        "range_m": "float64",
    }
    times, tags, dense = back.to_array(np.arange(1, 9))
    np.testing.assert_array_equal(times, np.arange(1, 6))
    np.testing.assert_array_equal(tags, [1, 2, 3])
    np.testing.assert_array_equal(dense, r)


def test_range_table_channels_must_be_chosen() -> None:
    rng = np.random.default_rng(12)
    a = RangeTable.from_array([1, 2, 3, 4, 5], [1, 2, 3], np.arange(1, 9), _ranges(rng), channel=2)
    b = RangeTable.from_array([1, 2, 3, 4, 5], [1, 2, 3], np.arange(1, 9), _ranges(rng), channel=5)
    both = RangeTable.from_frame(pd.concat([a.frame, b.frame]))
    assert both.channels == [2, 5]
    with pytest.raises(DatasetError, match="choose one with channel="):
        both.to_array(np.arange(1, 9))
    _, _, only5 = both.to_array(np.arange(1, 9), channel=5)
    np.testing.assert_array_equal(only5, b.to_array(np.arange(1, 9))[2])


def test_range_table_bad_inputs(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no time column"):
        RangeTable.from_frame(pd.DataFrame({"tag_id": [1], "anchor_id": [1], "range_m": [1.0]}))
    with pytest.raises(DatasetError, match=r"missing column\(s\) \['range_m'\]"):
        RangeTable.from_frame(pd.DataFrame({"epoch": [1], "tag_id": [1], "anchor_id": [1]}))
    with pytest.raises(DatasetError, match="column 'range_m' must be float64; bad value \\['far'\\]"):
        RangeTable.from_frame(
            pd.DataFrame({"epoch": [1], "tag_id": [1], "anchor_id": [1], "range_m": ["far"]})
        )
    with pytest.raises(DatasetError, match="array shape"):
        RangeTable.from_array([1], [1], [1, 2], np.zeros((1, 1, 3)))
    with pytest.raises(DatasetError, match="unknown table format"):
        read_table(tmp_path / "x.txt")
    with pytest.raises(DatasetError, match="no such file"):
        read_table(tmp_path / "x.csv")
    (tmp_path / "bag_without_metadata").mkdir()
    with pytest.raises(DatasetError, match=r"a folder, not a table .* metadata\.yaml, and this one has none"):
        read_table(tmp_path / "bag_without_metadata")


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_anchors_round_trip_and_refusals(tmp_path: Path, suffix: str) -> None:
    a = Anchors(np.arange(1, 9), np.random.default_rng(1).uniform(0, 18, size=(8, 3)))
    back = read_anchors(write_anchors(a, tmp_path / f"anchors{suffix}"))
    np.testing.assert_array_equal(back.ids, a.ids)
    np.testing.assert_array_equal(back.positions, a.positions)
    with pytest.raises(DatasetError, match="duplicate anchor_id"):
        Anchors(np.array([1, 1]), np.zeros((2, 3)))
    with pytest.raises(DatasetError, match="expected \\(M, 3\\)"):
        Anchors(np.array([1]), np.zeros((1, 2)))
    bad = pd.DataFrame({"anchor_id": [1], "x": [np.nan], "y": [0.0], "z": [0.0]})
    with pytest.raises(DatasetError, match="non-finite"):
        Anchors.from_frame(bad)


def test_inter_and_truth_tables(tmp_path: Path) -> None:
    inter = InterRangeTable.from_frame(
        pd.DataFrame({"epoch": [1, 1, 2], "tag_a": [1, 2, 1], "tag_b": [2, 3, 3], "range_m": [1.5, 2.5, 3.5]})
    )
    dense = InterRangeTable.read(inter.write(tmp_path / "inter.csv")).to_array([1, 2], [1, 2, 3])
    assert dense.shape == (2, 3, 3)
    assert dense[0, 1, 0] == dense[0, 0, 1] == 1.5
    assert np.isnan(dense[1, 1, 2])
    truth = TruthTable.from_frame(
        pd.DataFrame({"t": [0.0, 0.5], "tag_id": [4, 4], "x": [1.0, 2.0], "y": [0.0, 0.0], "z": [3.0, 3.0]})
    )
    back = TruthTable.read(truth.write(tmp_path / "truth.parquet"))
    pos = back.to_array([0.0, 0.5, 1.0], [4])
    np.testing.assert_array_equal(pos[:2, 0, 0], [1.0, 2.0])
    assert np.isnan(pos[2]).all()
    with pytest.raises(DatasetError, match="missing column"):
        TruthTable.from_frame(pd.DataFrame({"epoch": [1], "tag_id": [1], "x": [0.0]}))
    write_table(pd.DataFrame({"a": [1]}), tmp_path / "deep" / "a.csv")
    assert (tmp_path / "deep" / "a.csv").is_file()


@pytest.mark.parametrize(
    ("columns", "said"),
    [
        (
            ["anchor_id", "x", "y", "z"],
            r"no tag_id column \(anchor_id, x, y, z: it looks like an anchors table\)",
        ),
        (["t", "x", "y", "z"], r"no tag_id column; a truth table has tag_id, x, y, z"),
    ],
)
def test_truth_without_tag_ids_names_that_column(columns: list[str], said: str) -> None:
    """A truth table needs no time column (one place per tag at rest), so an anchors table given as the
    truth lacks its tag_id, not a time: it said "no time column; expected 'epoch' or 't'"."""
    frame = pd.DataFrame({c: [1.0, 2.0] for c in columns})
    with pytest.raises(DatasetError, match=f"^anchors.csv: {said}.*found {re.escape(str(columns))}$"):
        TruthTable.from_frame(frame, source="anchors.csv")


@pytest.mark.parametrize(
    ("name", "text"),
    [
        ("plain.csv", "t,tag_id,anchor_id,range_m\n1.5,5,1,2.25\n2.5,5,2,3.5\n"),
        ("spaces.csv", " t , tag_id , anchor_id , range_m \n 1.5 , 5 , 1 , 2.25 \n 2.5 , 5 , 2 , 3.5 \n"),
        ("tabs.csv", "t\ttag_id\tanchor_id\trange_m\n1.5\t5\t1\t2.25\n2.5\t5\t2\t3.5\n"),
        ("semi.csv", "t;tag_id;anchor_id;range_m\n1.5;5;1;2.25\n2.5;5;2;3.5\n"),
        ("tabs.tsv", "t\ttag_id\tanchor_id\trange_m\n1.5\t5\t1\t2.25\n2.5\t5\t2\t3.5\n"),
        ("notes.csv", "# ranges of run 3\nt,tag_id,anchor_id,range_m\n1.5,5,1,2.25\n# a gap\n2.5,5,2,3.5\n"),
        ("bom.csv", "\ufefft,tag_id,anchor_id,range_m\n1.5,5,1,2.25\n2.5,5,2,3.5\n"),
        ("packed.csv.gz", "t,tag_id,anchor_id,range_m\n1.5,5,1,2.25\n2.5,5,2,3.5\n"),
    ],
)
def test_text_tables_as_spreadsheets_write_them(tmp_path: Path, name: str, text: str) -> None:
    import gzip

    path = tmp_path / name
    data = text.encode("utf-8")
    path.write_bytes(gzip.compress(data) if name.endswith(".gz") else data)
    table = RangeTable.read(path)
    assert list(table.frame.columns[:4]) == ["t", "tag_id", "anchor_id", "range_m"]
    np.testing.assert_array_equal(table.frame["range_m"], [2.25, 3.5])
    np.testing.assert_array_equal(table.frame["anchor_id"], [1, 2])


def test_a_decimal_comma_is_named_as_such(tmp_path: Path) -> None:
    """A semicolon table from a spreadsheet in a decimal-comma locale: the error says what the value is."""
    path = tmp_path / "semi.csv"
    path.write_text("t;tag_id;anchor_id;range_m\n1,5;5;1;2,25\n")
    with pytest.raises(
        DatasetError, match=r"semi.csv: column 't' must be float64; bad value \['1,5'\] at row 0 "
    ):
        RangeTable.read(path)
    with pytest.raises(
        DatasetError,
        match=r"\(a decimal comma or a thousands separator\? write plain numbers, a point for decimals\)$",
    ):
        RangeTable.read(path)
    path.write_text("t;tag_id;anchor_id;range_m\n1.5;5;1;two\n")
    with pytest.raises(DatasetError, match=r"bad value \['two'\] at row 0 \(line 2\)$"):
        RangeTable.read(path)


def test_unknown_and_damaged_text_tables_are_one_error(tmp_path: Path) -> None:
    (tmp_path / "r.xlsx").write_bytes(b"PK")
    with pytest.raises(DatasetError, match=r"r.xlsx: unknown table format '.xlsx'; expected .csv, .tsv"):
        read_table(tmp_path / "r.xlsx")
    (tmp_path / "r.parquet.gz").write_bytes(b"x")
    with pytest.raises(DatasetError, match=r"unknown table format '\.gz'"):
        read_table(tmp_path / "r.parquet.gz")
    (tmp_path / "bad.csv.gz").write_bytes(b"not gzip")
    with pytest.raises(DatasetError, match=r"bad\.csv\.gz: cannot read table"):
        read_table(tmp_path / "bad.csv.gz")


def test_padded_text_cells_are_read_without_their_spaces(tmp_path: Path) -> None:
    path = tmp_path / "fixes.csv"
    path.write_text("t, tag_id, x, status\n1.0, 5, 0.5, OK \n2.0, 5, , ILL_CONDITIONED \n3.0, 5, 0.7,\n")
    frame = read_table(path)
    assert frame["status"].tolist()[:2] == ["OK", "ILL_CONDITIONED"] and pd.isna(frame["status"].iloc[2])


def test_a_last_line_cut_off_mid_write_is_left_out_and_said(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A recorder killed mid-write leaves a partial last line: every complete row is read, the partial one
    is left out with a warning naming the file; a complete last line without a line end is kept."""
    from uwbswarm.io.tables import read_table

    path = tmp_path / "r.csv"
    path.write_bytes(b"t,tag_id,anchor_id,range_m\n0.1,1,2,3.5\n0.2,1,3,4.25\n0.3,1,")
    with caplog.at_level("WARNING"):
        frame = read_table(path)
    assert len(frame) == 2 and frame["range_m"].tolist() == [3.5, 4.25]
    assert "r.csv: its last line is incomplete" in caplog.text
    path.write_bytes(b"t,tag_id,anchor_id,range_m\n0.1,1,2,3.5\n0.2,1,3,4.25")
    assert len(read_table(path)) == 2
