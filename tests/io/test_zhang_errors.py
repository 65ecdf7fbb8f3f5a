"""Bad files: each error message of the reader, strict (raises) and collected (check_dataset); mismatches."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from zhang_synthetic import POINTS

from uwbswarm.errors import DatasetError
from uwbswarm.io import ProblemKind, check_dataset, load_mat, read_dataset, save_mat

STRAIGHT = "Raw_data/Environment0/Flying_straight"
P3 = f"{STRAIGHT}/Flying_point3"
Change = Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]]


def _rewrite(root: Path, rel: str, change: Change) -> None:
    path = root / rel
    save_mat(path, change(load_mat(path)))


def _set(name: str, value: np.ndarray) -> Change:
    return lambda _: {name: value}


def _edit(
    name: str, fn: Callable[[np.ndarray], np.ndarray]
) -> Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]]:
    return lambda v: {name: fn(v[name].copy())}


def _hex_row(value: np.ndarray, row: int, text: str) -> np.ndarray:
    value[row] = list(text)
    return value


def _corrupt_bytes(root: Path, rel: str) -> None:
    (root / rel).write_bytes(b"MATLAB 5.0 MAT-file, but then nothing sensible" + bytes(200))


# (what to do to the copy, kind, regex of the message after the path)
CASES: list[tuple[str, Callable[[Path], None], ProblemKind, str]] = [
    (
        "anchors transposed",
        lambda r: _rewrite(
            r, "Environment0/Anchors.mat", _edit("Anchors", lambda a: np.ascontiguousarray(a.T))
        ),
        ProblemKind.SHAPE,
        r"Environment0/Anchors\.mat: variable 'Anchors' has shape \(8, 3\); "
        r"expected \(3, 8\) uint16 centimetres",
    ),
    (
        "anchors in double",
        lambda r: _rewrite(r, "Environment0/Anchors.mat", _edit("Anchors", lambda a: a.astype(np.float64))),
        ProblemKind.DTYPE,
        r"Environment0/Anchors\.mat: variable 'Anchors' is double \(3, 8\); "
        r"expected \(3, 8\) uint16 centimetres",
    ),
    (
        "anchors variable renamed",
        lambda r: _rewrite(r, "Environment1/Anchors.mat", lambda v: {"A": v["Anchors"]}),
        ProblemKind.MISSING_VARIABLE,
        r"Environment1/Anchors\.mat: no variable 'Anchors' \(found \['A'\]\); "
        r"expected \(3, 8\) uint16 centimetres",
    ),
    (
        "anchors file missing",
        lambda r: (r / "Environment1/Anchors.mat").unlink(),
        ProblemKind.MISSING_FILE,
        r"Environment1/Anchors\.mat: no such file; expected variable 'Anchors' \(3, 8\) uint16 centimetres",
    ),
    (
        "range matrix missing",
        lambda r: (r / f"{P3}/Distance_Anchor_Label/Dis_anchor_label_ch2.mat").unlink(),
        ProblemKind.MISSING_FILE,
        r"Flying_point3/Distance_Anchor_Label/Dis_anchor_label_ch2\.mat: no such file; "
        r"expected variable 'Dis_anchor_label_ch2' \(8, 7\) uint16 centimetres",
    ),
    (
        "range matrix garbage",
        lambda r: _corrupt_bytes(r, f"{P3}/Distance_Anchor_Label/Dis_anchor_label_ch3.mat"),
        ProblemKind.UNREADABLE,
        r"Dis_anchor_label_ch3\.mat: cannot read MAT-file",
    ),
    (
        "range matrix with 6 UAVs",
        lambda r: _rewrite(
            r,
            f"{P3}/Distance_Anchor_Label/Dis_anchor_label_ch2.mat",
            _edit("Dis_anchor_label_ch2", lambda a: a[:, :6]),
        ),
        ProblemKind.SHAPE,
        r"Dis_anchor_label_ch2\.mat: variable 'Dis_anchor_label_ch2' has shape \(8, 6\); "
        r"expected \(8, 7\) uint16 centimetres",
    ),
    (
        "inter matrix in uint16",
        lambda r: _rewrite(
            r,
            f"{P3}/Distance_Label_Label/Dis_label_label_ch2.mat",
            _edit("Dis_label_label_ch2", lambda a: a.astype(np.uint16)),
        ),
        ProblemKind.DTYPE,
        r"Dis_label_label_ch2\.mat: variable 'Dis_label_label_ch2' is uint16 \(7, 7\); "
        r"expected \(7, 7\) double centimetres",
    ),
    (
        "fixes with 2 columns",
        lambda r: _rewrite(
            r,
            f"{P3}/Position_Label/Position_label_ch3.mat",
            _edit("Position_label_ch3", lambda a: a[:, :2].copy()),
        ),
        ProblemKind.SHAPE,
        r"Position_label_ch3\.mat: variable 'Position_label_ch3' has shape \(7, 2\); "
        r"expected \(7, 3\) double",
    ),
    (
        "hex frame a byte short",
        lambda r: _rewrite(
            r, f"{P3}/Original_data/data_hex_orgin_ch2.mat", _edit("data_hex_orgin_ch2", lambda a: a[:-1])
        ),
        ProblemKind.SHAPE,
        r"data_hex_orgin_ch2\.mat: variable 'data_hex_orgin_ch2' has shape \(895, 2\); "
        r"expected \(896, 2\) char hex digits",
    ),
    (
        "hex frame with a bad digit",
        lambda r: _rewrite(
            r,
            f"{P3}/Original_data/data_hex_orgin_ch2.mat",
            _edit("data_hex_orgin_ch2", lambda a: _hex_row(a, 4, "G0")),
        ),
        ProblemKind.UNREADABLE,
        r"data_hex_orgin_ch2\.mat: variable 'data_hex_orgin_ch2'.*row 5 is 'G0'",
    ),
    (
        "hex frame stored as numbers",
        lambda r: _rewrite(
            r, f"{P3}/Original_data/data_hex_orgin_ch3.mat", _set("data_hex_orgin_ch3", np.zeros((896, 2)))
        ),
        ProblemKind.DTYPE,
        r"variable 'data_hex_orgin_ch3' is double \(896, 2\); expected \(896, 2\) char hex digits",
    ),
    (
        "a point lacks one channel",
        lambda r: [p.unlink() for p in (r / f"{STRAIGHT}/Flying_point2").rglob("*_ch3.mat")],
        ProblemKind.MISSING_FILE,
        r"Flying_point2: files for channels \[2\]; the flight has channels \[2, 3\]",
    ),
    (
        "planned trajectory too short",
        lambda r: _rewrite(
            r,
            "Environment0/Flying_path/Flying_straight/Position_UAV3.mat",
            _edit("Position_UAV3", lambda a: a[:, :-1]),
        ),
        ProblemKind.SHAPE,
        rf"Position_UAV3\.mat: variable 'Position_UAV3' has shape \(3, {POINTS - 1}\); "
        rf"expected \(3, {POINTS}\) double metres",
    ),
    (
        "a UAV file missing",
        lambda r: (r / "Environment1/Flying_path/Flying_circle/Position_UAV4.mat").unlink(),
        ProblemKind.LAYOUT,
        r"Flying_circle: UAV files \[1, 2, 3, 5, 6, 7\]; expected Position_UAV1\.\.7 without gaps",
    ),
    (
        "flight stack one point short",
        lambda r: _rewrite(
            r,
            f"{STRAIGHT}/Distance_Anchor_Label/Distance_anchor_label_ch2.mat",
            _edit("Distance_anchor_label_ch2", lambda a: np.ascontiguousarray(a[:, :, :-1])),
        ),
        ProblemKind.SHAPE,
        rf"variable 'Distance_anchor_label_ch2' has shape \(8, 7, {POINTS - 1}\); "
        rf"expected \(8, 7, {POINTS}\) uint16 centimetres",
    ),
    (
        "flight fixes file missing",
        lambda r: (r / f"{STRAIGHT}/Position_Label/position_label_ch3.mat").unlink(),
        ProblemKind.MISSING_FILE,
        r"Position_Label/position_label_ch3\.mat: no such file; expected variable 'position_label_ch3'",
    ),
    (
        "flight hex file of the wrong length",
        lambda r: _rewrite(
            r,
            f"{STRAIGHT}/Original_data/data_hex_orgin_ch3.mat",
            _edit("data_hex_orgin_ch3", lambda a: a[:-896]),
        ),
        ProblemKind.SHAPE,
        rf"variable 'data_hex_orgin_ch3' has shape \({896 * (2 * POINTS - 1)}, 2\); expected "
        rf"\({896 * 2 * POINTS}, 2\) char hex digits",
    ),
]


@pytest.mark.parametrize(("name", "corrupt", "kind", "message"), CASES, ids=[c[0] for c in CASES])
def test_each_bad_file_raises_and_is_reported(
    synthetic_copy: Path, name: str, corrupt: Callable[[Path], None], kind: ProblemKind, message: str
) -> None:
    corrupt(synthetic_copy)
    with pytest.raises(DatasetError, match=re.escape(str(synthetic_copy)) + ".*" + message):
        read_dataset(synthetic_copy, static=False)
    report = check_dataset(synthetic_copy, static=False)
    assert not report.ok
    hits = [p for p in report.problems if re.search(message, p.message)]
    assert len(hits) == 1, [p.message for p in report.problems]
    assert hits[0].kind is kind
    assert not hits[0].path.startswith("/")


def test_check_collects_every_problem_and_goes_on(synthetic_copy: Path) -> None:
    CASES[0][1](synthetic_copy)  # anchors of Environment0
    CASES[4][1](synthetic_copy)  # a per-point file
    CASES[14][1](synthetic_copy)  # an Environment1 UAV file
    report = check_dataset(synthetic_copy)
    kinds = sorted(p.kind.value for p in report.problems)
    assert kinds == ["layout", "missing-file", "shape"]
    # everything else was still read
    ds = report.dataset
    assert 0 not in ds.environments and 1 in ds.environments  # Environment0's anchors were unreadable
    assert len(ds.static) == 4
    assert ds.files_read > 100


def test_cross_check_mismatches_are_reported_not_raised(synthetic_copy: Path) -> None:
    _rewrite(
        synthetic_copy,
        f"{P3}/Distance_Anchor_Label/Dis_anchor_label_ch2.mat",
        _edit("Dis_anchor_label_ch2", lambda a: a + np.uint16(1)),
    )
    ds = read_dataset(synthetic_copy)  # strict, yet no exception: the copies disagree, the files are sound
    assert {p.kind for p in ds.problems} == {ProblemKind.MISMATCH}
    assert ds.mismatches == ds.problems
    messages = sorted(p.message for p in ds.problems)
    assert len(messages) == 2
    assert re.search(
        r"Dis_anchor_label_ch2\.mat: variable 'Dis_anchor_label_ch2' differs from the dis fields of "
        r"the raw frame data_hex_orgin_ch2\.mat \(blocks by position\): 5\d of 56 values differ",
        messages[1],
    )
    assert re.search(
        r"Distance_anchor_label_ch2\.mat: .* differs from the per-point files at points \[3\]", messages[0]
    )
    # neither copy is silently preferred: the per-point value is what the file holds
    assert ds.flight("straight").measurement(3, 2).dis_cm.max() > 0


def test_bad_frames_and_derived_matrices_and_cumulative_prefix(synthetic_copy: Path) -> None:
    _rewrite(
        synthetic_copy,
        f"{P3}/Original_data/data_hex_orgin_ch3.mat",
        _edit("data_hex_orgin_ch3", lambda a: _hex_row(a, 895, "00")),
    )
    _rewrite(
        synthetic_copy,
        f"{P3}/Distance_Label_Label/Dis_label_label_ch2.mat",
        _edit("Dis_label_label_ch2", lambda a: a * 1.01),
    )
    _rewrite(
        synthetic_copy,
        f"{STRAIGHT}/Original_data/data_hex_orgin_ch3.mat",
        _edit("data_hex_orgin_ch3", lambda a: _hex_row(a, 900, "AB")),
    )
    ds = read_dataset(synthetic_copy)
    got = {(p.kind, p.path.rsplit("/", 1)[-1]): p.message for p in ds.problems}
    assert "ends 00; expected 55 00 ... ee" in got[(ProblemKind.BAD_FRAME, "data_hex_orgin_ch3.mat")]
    assert (
        "pairwise distances of Position_label_ch2" in got[(ProblemKind.MISMATCH, "Dis_label_label_ch2.mat")]
    )
    flight_hex = [
        p.message for p in ds.problems if p.path == f"{STRAIGHT}/Original_data/data_hex_orgin_ch3.mat"
    ]
    assert any("cumulative part does not repeat the frames of channel(s) [2]" in m for m in flight_hex)
    assert any("differ from the per-point frames at points [3]" in m for m in flight_hex)


def test_static_capture_without_frames_and_bad_folders(synthetic_copy: Path) -> None:
    base = synthetic_copy / "Technical_validation/Range_error/Outdoor_Range_error"
    cap = next(base.rglob("data_hex*.mat"))
    save_mat(cap, {"data_hex": np.array([list("55"), list("00")] * 50)})
    wrong = base / "Indoor_LOS_CH2" / "1"
    wrong.mkdir(parents=True)
    (base / "Outdoor_LOS_CH2" / "9").mkdir(parents=True)
    save_mat(base / "Outdoor_LOS_CH2" / "9" / "data_hex1.mat", {"data_hex": np.array([list("55")])})
    report = check_dataset(synthetic_copy)
    msgs = [p.message for p in report.problems]
    assert any("no complete ANCHOR_FRAME0 in 100 bytes" in m for m in msgs)
    assert any("a Indoor folder inside Outdoor_Range_error" in m for m in msgs)
    assert any("distance folder 9; expected 1..7" in m for m in msgs)


def test_not_a_dataset(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no such folder"):
        read_dataset(tmp_path / "nothing")
    with pytest.raises(DatasetError, match="expected a Zhang 2025 Data_set/ root"):
        check_dataset(tmp_path)
