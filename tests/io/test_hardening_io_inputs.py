"""Hardening (issue 16), inputs of io: a damaged compressed .mat and implausible positions are named errors.

Each case is one the issue found: ``zlib.error`` escaping from a corrupted ``.mat`` (decode, dataset check,
dataset convert, a replay), and a dataset whose position files hold NaN or 1e12 passing ``dataset check``
with ``0 problem(s)`` and going into ``truth.csv``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uwbswarm.device.sources import ReplaySource
from uwbswarm.errors import DatasetError
from uwbswarm.io import load_mat, save_mat
from uwbswarm.io.capture import decode_capture
from uwbswarm.io.zhang.dataset import ProblemKind
from uwbswarm.io.zhang.reader import check_dataset, read_dataset
from uwbswarm.protocol import AnchorFrame0
from uwbswarm.protocol.capture import bytes_to_hex_chars


def _damage(path: Path, at: int) -> Path:
    """Overwrite 6 bytes at ``at`` (from the end when negative) with 0xFF: the stream no longer checks."""
    raw = bytearray(path.read_bytes())
    start = at if at >= 0 else len(raw) + at
    raw[start : start + 6] = b"\xff" * 6
    path.write_bytes(bytes(raw))
    return path


def _hex_mat(tmp_path: Path, name: str = "data_hex") -> Path:
    dis = np.full((1, 8), np.nan)
    dis[0, :3] = [1.0, 2.0, 3.0]
    frames = b"".join(AnchorFrame0.from_ranges(dis, local_time_ms=20 * i).encode() for i in range(40))
    return save_mat(
        tmp_path / "capture.mat",
        {"Anchors": np.arange(24, dtype=np.uint16).reshape(3, 8), name: bytes_to_hex_chars(frames)},
    )


@pytest.mark.parametrize("at", [-20, -60, -200])  # junk after the stream, a cut stream, a bad checksum
def test_damaged_tail_names_the_file_and_the_variable(tmp_path: Path, at: int) -> None:
    path = _damage(_hex_mat(tmp_path), at)  # inside the last variable's compressed stream
    with pytest.raises(
        DatasetError, match=r"capture\.mat: variable 'data_hex' \(element 2 at byte \d+\) is "
    ):
        load_mat(path)


def test_damaged_start_still_names_the_element(tmp_path: Path) -> None:
    path = _damage(_hex_mat(tmp_path), 128 + 8 + 4)  # inside the first variable's zlib header
    with pytest.raises(
        DatasetError,
        match=r"capture\.mat: the variable of element 1 at byte 128 \(name unreadable\) is corrupted",
    ):
        load_mat(path)


def test_decode_and_replay_of_a_damaged_mat_are_dataset_errors(tmp_path: Path) -> None:
    path = _damage(_hex_mat(tmp_path), -200)
    for read in (decode_capture, ReplaySource):
        with pytest.raises(DatasetError, match=r"variable 'data_hex'.*is corrupted"):
            read(path)


def _corrupt_position(root: Path, rel: str, value: float) -> None:
    path = root / rel
    (name, array), *_ = load_mat(path).items()
    array = np.array(array, dtype=np.float64)
    array.flat[1] = value
    save_mat(path, {name: array})


PLANNED = "Environment0/Flying_path/Flying_straight/Position_UAV2.mat"
FIXES = "Raw_data/Environment0/Flying_straight/Flying_point2/Position_Label/Position_label_ch2.mat"


@pytest.mark.parametrize(
    ("rel", "value"), [(PLANNED, np.nan), (PLANNED, 1e12), (FIXES, np.inf), (FIXES, -1e9)]
)
def test_non_finite_and_implausible_positions_are_problems(
    synthetic_copy: Path, rel: str, value: float
) -> None:
    _corrupt_position(synthetic_copy, rel, value)
    report = check_dataset(synthetic_copy, static=False)
    values = [p for p in report.problems if p.kind is ProblemKind.VALUE]
    assert len(values) == 1 and values[0].path == rel and not report.ok
    assert f"holds {value:g}" in values[0].message and "within 500 m" in values[0].message
    with pytest.raises(DatasetError, match="a position must be finite"):  # what convert reads with
        read_dataset(synthetic_copy, static=False)


def test_positions_at_the_edge_of_the_rated_range_are_not_problems(synthetic_copy: Path) -> None:
    _corrupt_position(synthetic_copy, PLANNED, 18.0 + 499.0)  # 499 m beyond the anchors' box in x
    assert check_dataset(synthetic_copy, static=False).ok
