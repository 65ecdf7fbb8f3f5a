"""MAT-file access: v5 through scipy, v7.3 written the way MATLAB does (HDF5, transposed, MATLAB_class)."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.io

from uwbswarm.errors import DatasetError
from uwbswarm.io.mat import char_rows, is_v73, load_mat, load_variable, matlab_class, save_mat, save_mat_v73


def _variables() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(7)
    return {
        "Anchors": np.array(
            [
                [0, 1800, 1800, 0, 0, 1800, 1800, 0],
                [0, 0, 1200, 1200, 0, 0, 1200, 1200],
                [0, 0, 0, 0, 790, 790, 790, 790],
            ],
            dtype=np.uint16,
        ),
        "Distance_anchor_label_ch2": rng.integers(0, 3000, size=(8, 7, 30)).astype(np.uint16),
        "Position_label_ch2": rng.normal(size=(7, 3)) * 500,
        "data_hex": np.array([list("55"), list("00"), list("EE"), list("0a")]),
    }


def test_v5_round_trip_keeps_matlab_shapes_and_classes(tmp_path: Path) -> None:
    v = _variables()
    path = save_mat(tmp_path / "a.mat", v)
    assert not is_v73(path)
    back = load_mat(path)
    for name, value in v.items():
        assert back[name].shape == value.shape
        assert matlab_class(back[name]) == matlab_class(value)
        np.testing.assert_array_equal(back[name], value)
    # scipy's default view agrees: a char 4x2 is four 2-character strings
    assert scipy.io.loadmat(path)["data_hex"].tolist() == ["55", "00", "EE", "0a"]


def test_v73_written_like_matlab_reads_back_transposed(tmp_path: Path) -> None:
    v = _variables()
    path = save_mat_v73(tmp_path / "b.mat", v)
    assert is_v73(path)
    assert path.read_bytes()[:10] == b"MATLAB 7.3"
    with h5py.File(path, "r") as f:
        # HDF5 holds MATLAB's column-major array with reversed dimensions
        assert f["Distance_anchor_label_ch2"].shape == (30, 7, 8)
        assert f["Anchors"].attrs["MATLAB_class"] == b"uint16"
        assert f["data_hex"].dtype == np.uint16 and f["data_hex"].shape == (2, 4)
    back = load_mat(path)
    for name, value in v.items():
        assert back[name].shape == value.shape, name
        np.testing.assert_array_equal(back[name], value)
    assert load_mat(path, names=["Anchors"]).keys() == {"Anchors"}
    np.testing.assert_array_equal(load_variable(path, "Position_label_ch2"), v["Position_label_ch2"])
    with pytest.raises(DatasetError, match=r"no variable 'nope'; found \['Anchors', "):
        load_variable(path, "nope")


def test_v73_by_hand_with_h5py(tmp_path: Path) -> None:
    """A file built directly with h5py, as MATLAB -v7.3 lays it out, without our writer."""
    path = tmp_path / "hand.mat"
    dis = np.arange(56, dtype=np.uint16).reshape(8, 7)
    with h5py.File(path, "w", userblock_size=512) as f:
        ds = f.create_dataset("Dis_anchor_label_ch3", data=dis.T)  # MATLAB 8x7 -> HDF5 (7, 8)
        ds.attrs["MATLAB_class"] = np.bytes_("uint16")
        e = f.create_dataset("empty", data=np.array([0, 0], dtype=np.uint64))
        e.attrs["MATLAB_class"] = np.bytes_("double")
        e.attrs["MATLAB_empty"] = np.uint8(1)
        f.create_group("#refs#")
    with open(path, "r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: x HDF5 schema 1.00 .".ljust(128))
    back = load_mat(path)
    np.testing.assert_array_equal(back["Dis_anchor_label_ch3"], dis)
    assert back["empty"].shape == (0, 0)
    assert "#refs#" not in back


def test_v73_struct_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "s.mat"
    with h5py.File(path, "w", userblock_size=512) as f:
        g = f.create_group("s")
        g.attrs["MATLAB_class"] = np.bytes_("struct")
    with pytest.raises(DatasetError, match="struct or cell"):
        load_mat(path)


def test_missing_and_garbage_files(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no such file"):
        load_mat(tmp_path / "none.mat")
    bad = tmp_path / "bad.mat"
    bad.write_bytes(b"this is not a MAT-file at all" * 10)
    with pytest.raises(DatasetError, match="cannot read MAT-file"):
        load_mat(bad)


def test_char_rows_refuses_wrong_rank() -> None:
    assert char_rows(np.array([list("AB"), list("CD")])).tolist() == ["AB", "CD"]
    with pytest.raises(DatasetError, match="rows, columns"):
        char_rows(np.array(list("ABC")))


def test_unsupported_dtype_is_refused(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="complex128"):
        save_mat_v73(tmp_path / "c.mat", {"z": np.zeros((2, 2), dtype=np.complex128)})
