"""Reader and writer on the synthetic dataset: values in SI units, quirks, round trip, v7.3 files."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from zhang_synthetic import CHANNELS, CIRCLE_IDS, INDOOR_ANCHORS_M, OUTDOOR_ANCHORS_M, POINTS, UAVS

from uwbswarm.errors import ConfigError, DatasetError
from uwbswarm.io import (
    Environment,
    Flight,
    PointChannel,
    Propagation,
    Site,
    StaticCapture,
    ZhangDataset,
    load_mat,
    read_dataset,
    save_mat_v73,
    write_dataset,
)
from uwbswarm.io.zhang.dataset import ProblemKind
from uwbswarm.io.zhang.model import INTER_IS_MEASURED, cm_to_m, m_to_cm_uint16, pairwise_distances

CM_ATOL_M = 0.005 + 1e-12  # ranges are rounded to whole centimetres
ATOL_M = 1e-9


def _assert_same(a: ZhangDataset, b: ZhangDataset) -> None:
    assert sorted(a.environments) == sorted(b.environments)
    for e, env in a.environments.items():
        np.testing.assert_array_equal(env.anchors_cm, b.environments[e].anchors_cm)
    assert [f.name for f in a.flights] == [f.name for f in b.flights]
    for fa, fb in zip(a.flights, b.flights, strict=True):
        np.testing.assert_array_equal(fa.planned_m, fb.planned_m)
        assert fa.measurements.keys() == fb.measurements.keys()
        for key, ma in fa.measurements.items():
            mb = fb.measurements[key]
            np.testing.assert_array_equal(ma.dis_cm, mb.dis_cm)
            np.testing.assert_array_equal(ma.fixes_cm, mb.fixes_cm)
            np.testing.assert_array_equal(ma.inter_cm, mb.inter_cm)
            assert ma.frame == mb.frame
        assert fa.stacks.keys() == fb.stacks.keys()
        for c, sa in fa.stacks.items():
            sb = fb.stacks[c]
            np.testing.assert_array_equal(sa.dis_cm, sb.dis_cm)
            np.testing.assert_array_equal(sa.fixes_cm, sb.fixes_cm)
            np.testing.assert_array_equal(sa.inter_cm, sb.inter_cm)
            assert sa.frames == sb.frames

    def key(s: StaticCapture) -> tuple[str, str, int, int, int]:
        return (s.site.value, s.propagation.value, s.channel, s.distance, s.capture)

    assert [(key(s), s.data) for s in sorted(a.static, key=key)] == [
        (key(s), s.data) for s in sorted(b.static, key=key)
    ]


def test_reads_back_what_was_built(synthetic: ZhangDataset, synthetic_root: Path) -> None:
    ds = read_dataset(synthetic_root)
    assert ds.problems == ()
    assert ds.files_read == 2 + 2 * (UAVS + POINTS * len(CHANNELS) * 4 + len(CHANNELS) * 4) + 4
    np.testing.assert_allclose(ds.environments[0].anchors.positions, OUTDOOR_ANCHORS_M, atol=ATOL_M)
    np.testing.assert_allclose(ds.environments[1].anchors.positions, INDOOR_ANCHORS_M, atol=ATOL_M)
    assert ds.environments[0].site is Site.OUTDOOR and ds.environments[1].site is Site.INDOOR
    _assert_same(synthetic, ds)
    built = synthetic.flight("straight")
    f = ds.flight("Flying_straight")
    assert f.points == tuple(range(1, POINTS + 1)) and f.channels == CHANNELS and f.uavs == UAVS
    assert f.planned_m is not None and f.planned_m.shape == (POINTS, UAVS, 3)
    assert f.ranges_m(2).shape == (POINTS, UAVS, 8)
    np.testing.assert_array_equal(np.isnan(f.ranges_m(3)), np.isnan(built.ranges_m(3)))
    np.testing.assert_array_equal(f.stacks[3].ranges_m, f.ranges_m(3))
    np.testing.assert_allclose(f.stacks[2].fixes_m, f.fixes_m(2), atol=ATOL_M)
    np.testing.assert_allclose(f.stacks[2].inter_from_fixes_m, pairwise_distances(f.fixes_m(2)), atol=ATOL_M)
    assert not INTER_IS_MEASURED and not PointChannel.INTER_IS_MEASURED


def test_si_conversions() -> None:
    np.testing.assert_array_equal(cm_to_m(np.array([0, 1, 65535], dtype=np.uint16)), [np.nan, 0.01, 655.35])
    np.testing.assert_array_equal(m_to_cm_uint16([np.nan, -1.0, 0.0, 0.014, 3.005]), [0, 0, 0, 1, 300])
    with pytest.raises(DatasetError, match="exceeds the uint16 cm limit"):
        m_to_cm_uint16([700.0])


def test_from_si_ranges_round_to_centimetres() -> None:
    r = np.full((UAVS, 8), 12.3456)
    r[2, 4] = np.nan
    m = PointChannel.from_si(1, 2, r, np.zeros((UAVS, 3)))
    assert m.dis_cm.shape == (8, UAVS) and m.dis_cm.dtype == np.uint16
    assert m.dis_cm[4, 2] == 0 and m.dis_cm[0, 0] == 1235
    np.testing.assert_allclose(m.ranges_m[~np.isnan(r)], r[~np.isnan(r)], atol=CM_ATOL_M)
    assert np.isnan(m.ranges_m[2, 4])
    np.testing.assert_array_equal(m.frame_dis_cm()[:UAVS].T, m.dis_cm)
    assert np.isnan(PointChannel.from_si(1, 2, r).fixes_m).all()


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: PointChannel.from_si(1, 2, np.zeros((7, 6))), r"ranges_m has shape \(7, 6\)"),
        (
            lambda: PointChannel.from_si(1, 2, np.zeros((7, 8)), np.zeros((6, 3))),
            r"fixes_m has shape \(6, 3\)",
        ),
        (
            lambda: PointChannel(1, 2, np.zeros((8, 7), np.uint16), np.zeros((7, 3)), np.zeros((7, 7)), b"x"),
            "frame has 1 bytes",
        ),
        (lambda: PointChannel(1, 2, np.zeros((8, 7)), np.zeros((7, 3)), np.zeros((7, 7)), b""), "uint16"),
        (lambda: Environment.from_si(0, np.zeros((7, 3))), r"anchors_m has shape \(7, 3\)"),
        (lambda: Environment.from_si(0, -np.ones((8, 3))), "0..655.35 m"),
        (lambda: Flight.from_si(0, "F", np.zeros((3, 7))), r"planned_m has shape \(3, 7\)"),
        (lambda: Flight.from_si(0, "F", np.zeros((3, 7, 3)), {2: np.zeros((3, 7, 7))}), "channel 2 ranges_m"),
        (
            lambda: Flight.from_measurements(0, "F", None, [PointChannel.from_si(2, 2, np.ones((7, 8)))]),
            r"points \[2\]",
        ),
        (lambda: StaticCapture.from_bytes("Outdoor", "LOS", 2, 8, 1, b""), "distance folder 8"),
        (
            lambda: StaticCapture.from_bytes("Mars", "LOS", 2, 1, 1, b""),
            "site 'Mars'; expected one of Outdoor, Indoor",
        ),
        (
            lambda: StaticCapture.from_bytes("Outdoor", "XLOS", 2, 1, 1, b""),
            "'XLOS'; expected one of LOS, NLOS",
        ),
    ],
)
def test_constructors_refuse_bad_arrays(call: object, match: str) -> None:
    with pytest.raises((DatasetError, ConfigError, ValueError), match=match):
        call()  # type: ignore[operator]


def test_enums_accept_strings() -> None:
    assert Site.parse("outdoor") is Site.OUTDOOR and Site.parse("INDOOR") is Site.INDOOR
    assert Propagation.parse("nlos") is Propagation.NLOS


def test_blocks_are_taken_by_position_even_with_id_ff(synthetic_root: Path) -> None:
    ds = read_dataset(synthetic_root)
    circle = ds.flight("circle")
    assert circle.environment == 1 and ds.problems == ()
    m = circle.measurement(3, 2)
    assert m.frame[2 + 27 * 5] == 0xFF  # block 5's id byte
    assert [m.frame[2 + 27 * k] for k in range(UAVS)] == list(CIRCLE_IDS)
    np.testing.assert_array_equal(m.frame_dis_cm()[5], m.dis_cm[:, 5])  # UAV6 = block 5
    assert (m.dis_cm[:, 5] > 0).any()


def test_static_captures_decode(synthetic_root: Path) -> None:
    ds = read_dataset(synthetic_root)
    by_site = {(s.site, s.propagation): s for s in ds.static}
    out = by_site[(Site.OUTDOOR, Propagation.NLOS)]
    assert out.true_m == 22.376 and out.channel == 5 and out.distance == 7
    assert len(out.offsets) == 6 and out.offsets[0] == 896 - 300
    assert out.dis_cm.shape == (6, 30, 8) and out.all_ranges_m.shape == (6, 30, 8)
    np.testing.assert_array_equal(out.all_ranges_m[:, 0, 0], out.range_m)
    assert np.isnan(out.all_ranges_m[:, 1:]).all()
    np.testing.assert_array_equal(np.diff(out.local_time_ms), 20)
    assert np.abs(out.error_m).max() < 1.0
    assert by_site[(Site.INDOOR, Propagation.NLOS)].true_m == 21.0
    assert read_dataset(synthetic_root, static=False).static == ()


def test_missing_measurements_are_not_an_error(synthetic_copy: Path) -> None:
    """Like the shared copy's Environment1: Flying_path present, Raw_data absent."""
    shutil.rmtree(synthetic_copy / "Raw_data" / "Environment1")
    ds = read_dataset(synthetic_copy)
    assert ds.problems == ()
    circle = ds.flight("Flying_circle")
    assert circle.points == () and circle.channels == () and circle.planned_m is not None
    with pytest.raises(DatasetError, match="no channel 2"):
        circle.ranges_m(2)
    with pytest.raises(DatasetError, match="no measurement for point 1 channel 2"):
        circle.measurement(1, 2)
    with pytest.raises(DatasetError, match="no flight 'hover'"):
        ds.flight("hover")


def test_writer_round_trip_and_scipy_view(tmp_path: Path, synthetic_root: Path) -> None:
    ds = read_dataset(synthetic_root)
    out = tmp_path / "copy"
    files = write_dataset(out, ds)
    assert len(files) == ds.files_read
    _assert_same(ds, read_dataset(out))
    for f in files:
        rel = f.relative_to(out)
        a, b = scipy.io.loadmat(synthetic_root / rel), scipy.io.loadmat(f)
        names = sorted(k for k in a if not k.startswith("__"))
        assert names == sorted(k for k in b if not k.startswith("__"))
        for k in names:
            assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape
            np.testing.assert_array_equal(a[k], b[k])


def test_cumulative_hex_is_written_and_optional(tmp_path: Path, synthetic: ZhangDataset) -> None:
    write_dataset(tmp_path / "cum", synthetic, static=False)
    write_dataset(tmp_path / "flat", synthetic, static=False, cumulative_hex=False)
    rel = "Raw_data/Environment0/Flying_straight/Original_data/data_hex_orgin_ch3.mat"
    assert load_mat(tmp_path / "cum" / rel)["data_hex_orgin_ch3"].shape == (896 * POINTS * 2, 2)
    assert load_mat(tmp_path / "flat" / rel)["data_hex_orgin_ch3"].shape == (896 * POINTS, 2)
    a, b = read_dataset(tmp_path / "cum"), read_dataset(tmp_path / "flat")
    assert a.problems == () and b.problems == ()
    assert a.flight("straight").stacks[3].cumulative and not b.flight("straight").stacks[3].cumulative
    assert a.flight("straight").stacks[3].frames == b.flight("straight").stacks[3].frames


def test_dataset_resaved_as_v73_reads_the_same(synthetic_copy: Path, synthetic_root: Path) -> None:
    """A user who re-saved every file with ``save -v7.3`` (HDF5) gets the same dataset."""
    for path in synthetic_copy.rglob("*.mat"):
        save_mat_v73(path, load_mat(path))
    raw = (synthetic_copy / "Environment0" / "Anchors.mat").read_bytes()
    assert raw.startswith(b"MATLAB 7.3") and raw[512:516] == b"\x89HDF"
    _assert_same(read_dataset(synthetic_root), read_dataset(synthetic_copy))


def test_letter_case_of_names_is_tolerated(synthetic_copy: Path) -> None:
    """Flying_straight/Flying_point1 of the real data has a lower-case ``position_label_chN.mat``."""
    folder = synthetic_copy / "Raw_data/Environment0/Flying_straight/Flying_point1/Position_Label"
    for c in CHANNELS:
        (folder / f"Position_label_ch{c}.mat").rename(folder / f"position_label_ch{c}.mat")
    ds = read_dataset(synthetic_copy)
    assert ds.problems == ()
    assert ds.flight("straight").measurement(1, 2).fixes_cm.shape == (UAVS, 3)


def test_writer_refuses_inconsistent_objects(tmp_path: Path, synthetic: ZhangDataset) -> None:
    env0 = synthetic.environments[0]
    wrong = ZhangDataset({1: Environment(1, env0.anchors_cm, dict(env0.flights))})
    with pytest.raises(DatasetError, match="filed under 1"):
        write_dataset(tmp_path / "x", wrong)
    twice = ZhangDataset(synthetic.environments, synthetic.static + synthetic.static[:1])
    with pytest.raises(DatasetError, match="same file"):
        write_dataset(tmp_path / "y", twice)


def test_a_missing_point_folder_is_a_problem(synthetic_copy: Path) -> None:
    """A point folder gone from a flight whose planned trajectory has it (a check said 0 problems, and
    convert wrote the flight without that epoch)."""
    flight = next(p for p in sorted((synthetic_copy / "Raw_data").glob("Environment*/*")) if p.is_dir())
    point = sorted(flight.glob("Flying_point*"))[-1]
    shutil.rmtree(point)
    ds = read_dataset(synthetic_copy, strict=False)
    said = [p.message for p in ds.problems if p.kind is ProblemKind.MISSING_FILE]
    assert any(f"no {point.name} (1 of the planned trajectory's" in m for m in said), said
    with pytest.raises(DatasetError, match=f"no {point.name}"):
        read_dataset(synthetic_copy, strict=True)
