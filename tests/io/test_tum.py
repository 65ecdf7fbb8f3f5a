"""TUM trajectory files: round trip, identity orientation, refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uwbswarm.errors import DatasetError
from uwbswarm.io.tum import read_tum, write_tum, write_tum_tags

ATOL_M = 1e-9


def test_round_trip_with_identity_orientation(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    t = np.arange(1.0, 31.0)
    p = rng.uniform(0, 20, size=(30, 3))
    path = write_tum(tmp_path / "traj.txt", t, p)
    first = path.read_text().splitlines()
    assert first[0] == "# timestamp tx ty tz qx qy qz qw"
    assert len(first[1].split()) == 8
    back = read_tum(path)
    np.testing.assert_allclose(back.timestamps, t, atol=ATOL_M)
    np.testing.assert_allclose(back.positions, p, atol=ATOL_M)
    np.testing.assert_array_equal(back.quaternions, np.tile([0.0, 0.0, 0.0, 1.0], (30, 1)))
    # the same columns evo's file_interface reads: plain whitespace-separated floats
    np.testing.assert_allclose(np.loadtxt(path)[:, 1:4], p, atol=ATOL_M)


def test_nan_poses_raise_unless_skipped(tmp_path: Path) -> None:
    p = np.array([[0.0, 0.0, 0.0], [np.nan, 1.0, 1.0], [2.0, 2.0, 2.0]])
    with pytest.raises(DatasetError, match="pose 1 is not finite"):
        write_tum(tmp_path / "a.txt", [0.0, 1.0, 2.0], p)
    back = read_tum(write_tum(tmp_path / "a.txt", [0.0, 1.0, 2.0], p, skip_nan=True))
    np.testing.assert_array_equal(back.timestamps, [0.0, 2.0])


@pytest.mark.parametrize(
    ("t", "p", "q", "match"),
    [
        ([0.0, 1.0], np.zeros((3, 3)), None, "expected"),
        ([1.0, 0.0], np.zeros((2, 3)), None, "strictly increasing"),
        ([0.0, 1.0], np.zeros((2, 3)), np.ones((2, 4)), "unit quaternions"),
    ],
)
def test_bad_inputs(tmp_path: Path, t: list[float], p: np.ndarray, q: np.ndarray | None, match: str) -> None:
    with pytest.raises(DatasetError, match=match):
        write_tum(tmp_path / "x.txt", t, p, q)


def test_bad_files(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no such file"):
        read_tum(tmp_path / "none.txt")
    (tmp_path / "seven.txt").write_text("0 1 2 3 0 0 0\n")
    with pytest.raises(DatasetError, match="7 columns"):
        read_tum(tmp_path / "seven.txt")
    (tmp_path / "text.txt").write_text("a b c d e f g h\n")
    with pytest.raises(DatasetError, match="not a TUM trajectory"):
        read_tum(tmp_path / "text.txt")


def test_one_file_per_tag(tmp_path: Path) -> None:
    p = np.zeros((4, 3, 3))
    p[:, 1] = np.arange(12.0).reshape(4, 3)
    p[2, 1] = np.nan
    p[:, 2] = np.nan
    files = write_tum_tags(tmp_path, [1.0, 2.0, 3.0, 4.0], p, tag_ids=[5, 6, 7], prefix="fix_")
    assert [f.name for f in files] == ["fix_5.txt", "fix_6.txt"]  # tag 7 has no finite pose
    np.testing.assert_array_equal(read_tum(files[1]).timestamps, [1.0, 2.0, 4.0])
    with pytest.raises(DatasetError, match=r"expected \(N, K, 3\)"):
        write_tum_tags(tmp_path, [1.0], np.zeros((1, 3)))
    with pytest.raises(DatasetError, match="2 tag ids for 3 tags"):
        write_tum_tags(tmp_path, [1.0], np.zeros((1, 3, 3)), tag_ids=[1, 2])
