"""The shared copy of the Zhang 2025 dataset: every file reads, every cross-check agrees, round trip."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from uwbswarm.errors import DatasetError
from uwbswarm.io import Propagation, Site, ZhangDataset, load_mat, read_dataset, save_mat, write_dataset
from uwbswarm.protocol.linktrack import AnchorFrame0

ATOL_M = 1e-9
PLAN_ATOL_M = 0.01  # the doc quotes planned coordinates to the centimetre
OUTDOOR_ANCHORS_CM = [[0, 0, 0], [1800, 0, 0], [1800, 1200, 0], [0, 1200, 0],
                      [0, 0, 790], [1800, 0, 790], [1800, 1200, 790], [0, 1200, 790]]  # fmt: skip
INDOOR_ANCHORS_CM = [[0, 0, 0], [1880, 0, 0], [1880, 1500, 0], [0, 1500, 0],
                     [0, 0, 660], [1880, 0, 660], [1880, 1500, 660], [0, 1500, 660]]  # fmt: skip


@pytest.fixture(scope="module")
def shared(zhang_root: Path) -> ZhangDataset:
    return read_dataset(zhang_root)


def test_whole_copy_reads_without_problems(shared: ZhangDataset) -> None:
    assert shared.problems == ()
    assert shared.files_read == 2 + 28 + 2 * (30 * 16 + 16) + 1120
    assert [f.name for f in shared.flights] == [
        "Flying_climb",
        "Flying_straight",
        "Flying_circle",
        "Flying_disperse",
    ]
    np.testing.assert_allclose(shared.environments[0].anchors.positions, np.array(OUTDOOR_ANCHORS_CM) / 100)
    np.testing.assert_allclose(shared.environments[1].anchors.positions, np.array(INDOOR_ANCHORS_CM) / 100)
    for f in shared.flights:
        assert f.planned_m is not None and f.planned_m.shape == (30, 7, 3)
        measured = f.environment == 0  # the indoor measurements are not in the shared copy
        assert f.points == (tuple(range(1, 31)) if measured else ())
        assert f.channels == ((2, 3, 4, 5) if measured else ())
    straight = shared.flight("straight").planned_m
    assert straight is not None
    np.testing.assert_allclose(straight[0, 0], [2.58, 5.31, 4.75], atol=PLAN_ATOL_M)
    np.testing.assert_allclose(straight[-1, 0], [17.21, 5.22, 4.95], atol=PLAN_ATOL_M)


def test_all_240_outdoor_frames_decode_to_the_stored_matrices(shared: ZhangDataset) -> None:
    """Independent of the reader's bulk cross-check: the per-frame decoder, blocks by position."""
    n = 0
    for f in shared.flights[:2]:
        for (p, c), m in f.measurements.items():
            positional = AnchorFrame0.decode(m.frame).positional_distances_cm()
            np.testing.assert_array_equal(positional[:7].T, m.dis_cm, err_msg=f"{f.name} point {p} ch{c}")
            n += 1
    assert n == 240


def test_flight_stacks_equal_the_per_point_files(shared: ZhangDataset) -> None:
    for f in shared.flights[:2]:
        for c, s in f.stacks.items():
            assert s.cumulative and s.points == 30
            np.testing.assert_array_equal(s.ranges_m, f.ranges_m(c))
            np.testing.assert_array_equal(s.fixes_m, f.fixes_m(c))
            assert s.frames == b"".join(f.measurement(p, c).frame for p in f.points)


def test_quirks_of_the_shared_copy(zhang_root: Path, shared: ZhangDataset) -> None:
    raw = zhang_root / "Raw_data/Environment0/Flying_straight"
    # cumulative flight-level hex files: ch2 30 frames, ch3 60, ch4 90, ch5 120
    for j, c in enumerate((2, 3, 4, 5), start=1):
        assert load_mat(raw / f"Original_data/data_hex_orgin_ch{c}.mat")[f"data_hex_orgin_ch{c}"].shape == (
            896 * 30 * j,
            2,
        )
    # lower-case per-point file holding an upper-case variable
    assert (raw / "Flying_point1/Position_Label/position_label_ch2.mat").is_file()
    assert shared.flight("straight").measurement(1, 2).fixes_cm.shape == (7, 3)
    # block ids are not UAV ids: blocks are taken by position
    ids = {f.label: [f.measurement(1, 2).frame[2 + 27 * k] for k in range(30)] for f in shared.flights[:2]}
    assert ids["straight"][:7] == [0, 0, 1, 0, 1, 0, 1]
    assert ids["climb"][:7] == [1, 0, 1, 0, 1, 0, 1]
    assert ids["straight"][7:] == [0xFF] * 23
    # UAV-UAV distances are derived from the fixes
    m = shared.flight("climb").measurement(17, 4)
    fixes = m.fixes_m
    np.testing.assert_allclose(
        m.inter_from_fixes_m, np.linalg.norm(fixes[:, None] - fixes[None], axis=-1), atol=1e-9
    )


def test_static_ranging_tests(shared: ZhangDataset) -> None:
    assert len(shared.static) == 1120
    assert sum(len(s.offsets) for s in shared.static) == 101_303
    trues = {(s.site, s.distance): s.true_m for s in shared.static}
    assert trues[(Site.OUTDOOR, 7)] == 22.376 and trues[(Site.INDOOR, 7)] == 21.0
    assert trues[(Site.OUTDOOR, 3)] == trues[(Site.INDOOR, 3)] == 9.0
    los = [s for s in shared.static if s.site is Site.OUTDOOR and s.propagation is Propagation.LOS]
    assert len(los) == 4 * 7 * 10
    errors = np.concatenate([s.error_m for s in los])
    assert abs(float(np.nanmedian(errors))) < 0.5  # a LinkTrack in line of sight is decimetre-accurate
    s = los[0]
    assert np.median(np.diff(s.local_time_ms)) == 20  # 50 Hz


def test_round_trip_of_the_shared_copy(tmp_path: Path, zhang_root: Path, shared: ZhangDataset) -> None:
    """Read, write elsewhere, read back: identical arrays; scipy sees the same variables, dtypes, shapes."""
    subset = ZhangDataset(shared.environments, shared.static[::56])  # every flight file, 20 static captures
    out = tmp_path / "Data_set"
    files = write_dataset(out, subset)
    back = read_dataset(out)
    assert back.problems == ()
    for fa, fb in zip(shared.flights, back.flights, strict=True):
        np.testing.assert_array_equal(fa.planned_m, fb.planned_m)
        assert fa.measurements.keys() == fb.measurements.keys()
        for key, ma in fa.measurements.items():
            mb = fb.measurements[key]
            assert ma.frame == mb.frame
            for attr in ("dis_cm", "fixes_cm", "inter_cm"):
                a, b = getattr(ma, attr), getattr(mb, attr)
                assert a.dtype == b.dtype and np.array_equal(a, b)
        for c, sa in fa.stacks.items():
            assert np.array_equal(sa.dis_cm, fb.stacks[c].dis_cm) and sa.frames == fb.stacks[c].frames
    assert [s.data for s in back.static] == [s.data for s in subset.static]
    for f in files:
        rel = f.relative_to(out)
        src = zhang_root / rel
        if not src.exists():  # the one lower-case per-point file is written with the canonical spelling
            src = src.with_name(src.name.lower())
        a, b = scipy.io.loadmat(src), scipy.io.loadmat(f)
        va = {k: (v.dtype, v.shape) for k, v in a.items() if not k.startswith("__")}
        assert va == {k: (v.dtype, v.shape) for k, v in b.items() if not k.startswith("__")}, rel
        for k in va:
            assert np.array_equal(a[k], b[k]), (rel, k)


def test_the_documented_error_message_on_a_real_file(tmp_path: Path, zhang_root: Path) -> None:
    root = tmp_path / "Data_set"
    shutil.copytree(zhang_root / "Environment0", root / "Environment0")
    anchors = load_mat(root / "Environment0/Anchors.mat")["Anchors"]
    save_mat(root / "Environment0/Anchors.mat", {"Anchors": np.ascontiguousarray(anchors.T)})
    expected = (
        "Environment0/Anchors.mat: variable 'Anchors' has shape (8, 3); expected (3, 8) uint16 centimetres"
    )
    with pytest.raises(DatasetError) as err:
        read_dataset(root)
    assert str(err.value) == f"{root}/{expected}"
