"""The range contract of io/tables.py: keys (t, epoch, both), whole-number ids, duplicates, order, inter rows.

Every case is read back from a file, so that the errors are checked to name the file, the column and the row.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uwbswarm.errors import DatasetError
from uwbswarm.io.tables import Anchors, InterRangeTable, RangeTable
from uwbswarm.pipeline import SolveOptions, solve_ranges

# Anchors in general position (no four coplanar), so that every fix below is unambiguous.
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
EXACT_M = 1e-9


def _write(frame: pd.DataFrame, tmp_path: Path, name: str = "ranges.csv") -> Path:
    path = tmp_path / name
    frame.to_csv(path, index=False)
    return path


def _snapshot_rows(rng: np.random.Generator, n: int = 6) -> pd.DataFrame:
    """n snapshots of 2 tags x 8 anchors (epoch and t), noisy ranges to a slowly moving pair of tags."""
    rows = []
    for e in range(n):
        for k in (1, 2):
            p = np.array([5.0 + 0.3 * e + 3 * k, 4.0 + k, 2.0 + 0.1 * e])
            for m in range(8):
                t = 0.1 * e + 0.004 * m + 0.001 * k
                r = float(np.linalg.norm(p - ANCHORS_M[m]) + rng.normal(0.0, SIGMA_M))
                rows.append((e, t, k, m + 1, r))
    return pd.DataFrame(rows, columns=["epoch", "t", "tag_id", "anchor_id", "range_m"])


def test_t_only_is_the_key(tmp_path: Path) -> None:
    frame = _snapshot_rows(np.random.default_rng(1)).drop(columns="epoch")
    table = RangeTable.read(_write(frame, tmp_path))
    assert table.time_column == "t" and table.has_times
    assert table.frame["t"].dtype == np.float64
    assert table.frame["tag_id"].dtype == np.int64 and table.frame["anchor_id"].dtype == np.int64


def test_epoch_only_is_the_key(tmp_path: Path) -> None:
    frame = _snapshot_rows(np.random.default_rng(2)).drop(columns="t")
    frame["epoch"] = frame["epoch"].astype(float)  # 3.0 is a whole number: read as 3
    table = RangeTable.read(_write(frame, tmp_path))
    assert table.time_column == "epoch" and not table.has_times
    assert table.frame["epoch"].dtype == np.int64
    assert sorted(table.frame["epoch"].unique()) == list(range(6))


def test_both_epoch_is_the_key_and_t_each_ranges_time(tmp_path: Path) -> None:
    frame = _snapshot_rows(np.random.default_rng(3))
    table = RangeTable.read(_write(frame, tmp_path))
    assert table.time_column == "epoch" and table.has_times
    assert table.frame["epoch"].dtype == np.int64 and table.frame["t"].dtype == np.float64
    # Rows of one epoch keep their own times.
    per_epoch = table.frame.groupby("epoch")["t"].nunique()
    assert (per_epoch == 16).all()
    times, _, dense = table.to_array(np.arange(1, 9))
    np.testing.assert_array_equal(times, np.arange(6))
    assert dense.shape == (6, 2, 8) and np.isfinite(dense).all()
    # The pipeline solves by epoch: one estimate per epoch and tag.
    run = solve_ranges(Anchors(np.arange(1, 9), ANCHORS_M), table, options=SolveOptions(sigma=SIGMA_M))
    assert run.key == "epoch" and not run.asynchronous
    np.testing.assert_array_equal(run.estimates[0].times, np.arange(6))


def test_neither_key_names_the_file_and_columns(tmp_path: Path) -> None:
    frame = _snapshot_rows(np.random.default_rng(4)).drop(columns=["t", "epoch"])
    path = _write(frame, tmp_path)
    with pytest.raises(DatasetError) as err:
        RangeTable.read(path)
    msg = str(err.value)
    assert str(path) in msg and "no time column" in msg
    assert "['tag_id', 'anchor_id', 'range_m']" in msg


@pytest.mark.parametrize(
    ("column", "value"),
    [("epoch", 1.5), ("tag_id", 1.7), ("anchor_id", 1.5)],
)
def test_fractional_ids_are_errors_naming_column_and_row(tmp_path: Path, column: str, value: float) -> None:
    frame = _snapshot_rows(np.random.default_rng(5))
    frame[column] = frame[column].astype(float)
    frame.loc[7, column] = value
    path = _write(frame, tmp_path)
    with pytest.raises(DatasetError) as err:
        RangeTable.read(path)
    msg = str(err.value)
    assert str(path) in msg
    assert f"column {column!r} must hold whole numbers" in msg
    assert "row 7 (line 9) has" in msg and str(value) in msg


def test_fractional_id_message_shows_the_plain_value(tmp_path: Path) -> None:
    frame = _snapshot_rows(np.random.default_rng(5))
    frame["epoch"] = frame["epoch"].astype(float)
    frame.loc[7, "epoch"] = 1.5
    with pytest.raises(DatasetError, match=r"row 7 \(line 9\) has 1\.5$"):
        RangeTable.read(_write(frame, tmp_path))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_time_is_an_error(tmp_path: Path, bad: float) -> None:
    frame = _snapshot_rows(np.random.default_rng(6)).drop(columns="epoch")
    frame.loc[3, "t"] = bad
    path = _write(frame, tmp_path)
    with pytest.raises(DatasetError, match=re.escape(f"{path}: column 't' must be finite seconds; row 3")):
        RangeTable.read(path)


def test_non_finite_time_is_an_error_with_epoch_too(tmp_path: Path) -> None:
    frame = _snapshot_rows(np.random.default_rng(6))
    frame.loc[5, "t"] = np.nan
    with pytest.raises(DatasetError, match="column 't' must be finite seconds; row 5"):
        RangeTable.read(_write(frame, tmp_path))


@pytest.mark.parametrize("with_channel", [False, True])
def test_conflicting_duplicates_name_the_first_one(tmp_path: Path, with_channel: bool) -> None:
    frame = _snapshot_rows(np.random.default_rng(7)).drop(columns="epoch")
    if with_channel:
        frame["channel"] = 2
    dup1 = frame.iloc[[20]].assign(range_m=frame["range_m"].iloc[20] + 0.5)
    dup2 = frame.iloc[[40]].assign(range_m=frame["range_m"].iloc[40] + 0.5)
    path = _write(pd.concat([frame, dup2, dup1], ignore_index=True), tmp_path)
    with pytest.raises(DatasetError) as err:
        RangeTable.read(path)
    msg = str(err.value)
    first = frame.iloc[20]  # the earlier of the two in key order
    assert str(path) in msg and "duplicate measurement" in msg and "different ranges" in msg
    assert f"t={first['t']}" in msg
    assert re.search(rf"tag_id={int(first['tag_id'])}(\.0)?, anchor_id={int(first['anchor_id'])}(\.0)?", msg)
    assert f"{first['range_m']}" in msg
    assert ("channel=2" in msg) == with_channel


def test_conflicting_duplicate_message_shows_integer_ids(tmp_path: Path) -> None:
    frame = pd.DataFrame({"t": [0.5, 0.5], "tag_id": [1, 1], "anchor_id": [1, 1], "range_m": [2.0, 3.0]})
    with pytest.raises(DatasetError, match=r"t=0\.5, tag_id=1, anchor_id=1 with"):
        RangeTable.read(_write(frame, tmp_path))


def test_same_link_on_two_channels_is_not_a_duplicate(tmp_path: Path) -> None:
    frame = pd.DataFrame(
        {"t": [0.5, 0.5], "tag_id": [1, 1], "anchor_id": [1, 1], "channel": [2, 5], "range_m": [2.0, 3.0]}
    )
    table = RangeTable.read(_write(frame, tmp_path))
    assert len(table.frame) == 2 and table.merged == 0 and table.channels == [2, 5]


def test_exact_duplicates_are_merged_and_counted(tmp_path: Path) -> None:
    frame = _snapshot_rows(np.random.default_rng(8)).drop(columns="epoch")
    repeats = frame.iloc[[3, 3, 17, 60]]  # row 3 three times in all, 17 and 60 twice
    table = RangeTable.read(_write(pd.concat([frame, repeats], ignore_index=True), tmp_path))
    assert table.merged == 4
    assert len(table.frame) == len(frame)
    clean = RangeTable.from_frame(frame)
    pd.testing.assert_frame_equal(table.frame, clean.frame)
    run = solve_ranges(Anchors(np.arange(1, 9), ANCHORS_M), table, options=SolveOptions(sigma=SIGMA_M))
    assert run.counts["duplicate rows merged"] == 4
    assert run.counts["ranges"] == len(frame)
    assert "duplicate rows merged" not in solve_ranges(Anchors(np.arange(1, 9), ANCHORS_M), clean).counts


def test_inter_exact_duplicates_are_merged_and_counted(tmp_path: Path) -> None:
    frame = pd.DataFrame(
        {"t": [0.5, 0.5, 0.6], "node_a": [1, 1, 1], "node_b": [2, 2, 2], "range_m": [3.0, 3.0, 3.1]}
    )
    table = InterRangeTable.read(_write(frame, tmp_path, "inter.csv"))
    assert table.merged == 1 and len(table.frame) == 2


def test_unsorted_times_give_the_same_result_as_sorted(tmp_path: Path) -> None:
    frame = _snapshot_rows(np.random.default_rng(9)).drop(columns="epoch")
    shuffled = frame.sample(frac=1.0, random_state=np.random.default_rng(10))
    a = RangeTable.read(_write(frame, tmp_path, "sorted.csv"))
    b = RangeTable.read(_write(shuffled, tmp_path, "shuffled.csv"))
    assert np.all(np.diff(b.frame["t"].to_numpy()) >= 0)
    pd.testing.assert_frame_equal(a.frame, b.frame)
    anchors = Anchors(np.arange(1, 9), ANCHORS_M)
    for track in ("none", "ekf"):
        ea = solve_ranges(anchors, a, options=SolveOptions(sigma=SIGMA_M, track=track)).estimates[0]
        eb = solve_ranges(anchors, b, options=SolveOptions(sigma=SIGMA_M, track=track)).estimates[0]
        np.testing.assert_array_equal(ea.times, eb.times)
        np.testing.assert_allclose(ea.positions, eb.positions, atol=EXACT_M)
        np.testing.assert_array_equal(ea.status, eb.status)


def test_old_inter_columns_are_read_as_node_a_node_b(tmp_path: Path) -> None:
    old = pd.DataFrame(
        {"epoch": [0, 0, 1], "tag_a": [1, 1, 2], "tag_b": [2, 3, 3], "range_m": [1.0, 2.0, 3.0]}
    )
    new = old.rename(columns={"tag_a": "node_a", "tag_b": "node_b"})
    a = InterRangeTable.read(_write(old, tmp_path, "old.csv"))
    b = InterRangeTable.read(_write(new, tmp_path, "new.csv"))
    assert list(a.frame.columns) == ["epoch", "node_a", "node_b", "range_m"]
    pd.testing.assert_frame_equal(a.frame, b.frame)
    dense = a.to_array([0, 1], [1, 2, 3])
    assert dense[0, 0, 1] == dense[0, 1, 0] == 1.0 and dense[1, 2, 1] == 3.0 and np.isnan(dense[1, 0, 1])


def test_a_node_ranging_to_itself_is_an_error(tmp_path: Path) -> None:
    frame = pd.DataFrame(
        {"t": [0.1, 0.2, 0.3], "node_a": [1, 4, 2], "node_b": [2, 4, 4], "range_m": [1.0] * 3}
    )
    path = _write(frame, tmp_path, "inter.csv")
    with pytest.raises(DatasetError, match=re.escape(f"{path}: row 1 (line 3) ranges node 4 to itself")):
        InterRangeTable.read(path)


def test_inter_fractional_node_is_an_error(tmp_path: Path) -> None:
    frame = pd.DataFrame({"t": [0.1, 0.2], "node_a": [1.0, 2.5], "node_b": [2, 3], "range_m": [1.0, 1.0]})
    with pytest.raises(DatasetError, match="column 'node_a' must hold whole numbers; row 1"):
        InterRangeTable.read(_write(frame, tmp_path, "inter.csv"))


def test_inter_conflicting_duplicates_are_an_error(tmp_path: Path) -> None:
    frame = pd.DataFrame({"t": [0.5, 0.5], "node_a": [1, 1], "node_b": [2, 2], "range_m": [3.0, 3.2]})
    with pytest.raises(DatasetError, match=r"duplicate measurement t=0\.5"):
        InterRangeTable.read(_write(frame, tmp_path, "inter.csv"))


def test_inter_without_key_names_the_columns(tmp_path: Path) -> None:
    frame = pd.DataFrame({"node_a": [1], "node_b": [2], "range_m": [1.0]})
    path = _write(frame, tmp_path, "inter.csv")
    with pytest.raises(DatasetError, match=re.escape(f"{path}: no time column")):
        InterRangeTable.read(path)


def test_a_non_numeric_value_and_a_duplicate_anchor_are_named_by_file_and_line(tmp_path: Path) -> None:
    from uwbswarm.io.tables import read_anchors

    frame = _snapshot_rows(np.random.default_rng(7))
    frame["range_m"] = frame["range_m"].astype(object)
    frame.loc[4, "range_m"] = "abc"
    path = _write(frame, tmp_path)
    with pytest.raises(DatasetError, match=re.escape(f"{path}: column 'range_m' must be float64; bad value")):
        RangeTable.read(path)
    with pytest.raises(DatasetError, match=re.escape("['abc'] at row 4 (line 6)")):
        RangeTable.read(path)
    anchors = _write(
        pd.DataFrame({"anchor_id": [1, 2, 1], "x": [0.0, 1.0, 2.0], "y": 0.0, "z": 0.0}), tmp_path, "a.csv"
    )
    with pytest.raises(
        DatasetError, match=re.escape(f"{anchors}: anchor_id 1 appears more than once (row 0 (line 2), row 2")
    ):
        read_anchors(anchors)
