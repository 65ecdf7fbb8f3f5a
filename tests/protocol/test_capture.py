"""Capture files: raw binary, the Zhang hex .mat form (both scipy shapes), and their errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.io
from protocol_samples import synthetic_frames

from uwbswarm.errors import DatasetError, FrameError
from uwbswarm.protocol.capture import bytes_to_hex_chars, hex_chars_to_bytes, read_capture

DATA = b"".join(synthetic_frames()) + bytes(range(256))


def test_hex_round_trip_in_both_scipy_shapes(tmp_path: Path) -> None:
    chars = bytes_to_hex_chars(DATA)
    assert chars.shape == (len(DATA),) and chars.dtype == np.dtype("<U2")
    assert chars[0] == "55" and chars[-1] == "FF"  # upper case, as MATLAB dec2hex writes
    assert hex_chars_to_bytes(chars) == DATA
    path = tmp_path / "data_hex.mat"
    scipy.io.savemat(path, {"data_hex": chars})
    as_chars = scipy.io.loadmat(path, chars_as_strings=False)["data_hex"]
    assert as_chars.shape == (len(DATA), 2)  # MATLAB char N x 2
    assert hex_chars_to_bytes(as_chars) == DATA
    assert hex_chars_to_bytes(scipy.io.loadmat(path)["data_hex"]) == DATA
    assert read_capture(path) == DATA


def test_lower_case_and_bytes_dtype_are_accepted() -> None:
    assert hex_chars_to_bytes(np.array(["55", "0a", "Ee"])) == b"\x55\x0a\xee"
    assert hex_chars_to_bytes(np.array([b"55", b"00"])) == b"\x55\x00"
    assert hex_chars_to_bytes(np.array([], dtype="<U2")) == b""


@pytest.mark.parametrize(
    ("arr", "pattern"),
    [
        (np.array(["55", "0G"]), "row 2 is '0G'; expected two hex digits"),
        (np.array(["55", "5"]), "row 2 is '5'"),
        (np.array([1, 2]), "dtype int64; expected characters"),
        (np.array(["555"]), "expected 2-character strings"),
        (np.array([["5", "5", "5"]]), r"shape \(1, 3\)"),
    ],
)
def test_bad_hex_arrays_name_the_row(arr: np.ndarray, pattern: str) -> None:
    with pytest.raises(FrameError, match=pattern):
        hex_chars_to_bytes(arr, source="x.mat: variable 'data_hex'")


def test_raw_binary_capture(tmp_path: Path) -> None:
    path = tmp_path / "capture.bin"
    path.write_bytes(DATA)
    assert read_capture(path) == DATA


def test_variable_choice_and_errors(tmp_path: Path) -> None:
    path = tmp_path / "two.mat"
    scipy.io.savemat(path, {"alpha": bytes_to_hex_chars(b"\x01"), "beta": bytes_to_hex_chars(b"\x02")})
    with pytest.raises(DatasetError, match=r"two.mat: cannot tell which variable .*'alpha', 'beta'"):
        read_capture(path)
    assert read_capture(path, variable="beta") == b"\x02"
    with pytest.raises(DatasetError, match="no variable 'gamma'"):
        read_capture(path, variable="gamma")
    named = tmp_path / "named.mat"
    scipy.io.savemat(
        named, {"data_hex_orgin_ch2": bytes_to_hex_chars(b"\x55"), "other": bytes_to_hex_chars(b"\x00")}
    )
    assert read_capture(named) == b"\x55"
    bad = tmp_path / "bad.mat"
    scipy.io.savemat(bad, {"data_hex": np.array(["5Z"])})
    with pytest.raises(DatasetError, match=r"bad.mat: variable 'data_hex': row 1 is '5Z'"):
        read_capture(bad)


def test_missing_and_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match=r"nope\.bin: no such capture file"):
        read_capture(tmp_path / "nope.bin")
    junk = tmp_path / "junk.mat"
    junk.write_bytes(b"not a mat file at all")
    with pytest.raises(DatasetError, match=r"junk\.mat: cannot read as a MATLAB"):
        read_capture(junk)
