"""Network self-calibration: exact recovery, gauge and reflection, a bad link, too few links, dimension."""

from __future__ import annotations

import logging

import numpy as np
import pandas as pd
import pytest

from uwbswarm.calibration import calibrate_anchors, calibrate_network, link_means
from uwbswarm.calibration.network_model import _to_gauge
from uwbswarm.errors import ConfigError, GeometryError
from uwbswarm.io.tables import Anchors, InterRangeTable

EXACT_M = 1e-6
#: Noisy recoveries are checked at 4 reported sigmas (a 6e-5 chance per coordinate of a false failure).
SIGMAS = 4.0


def layout(n: int, dim: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.zeros((n, 3))
    x[:, :dim] = rng.uniform(0.0, 10.0, (n, dim))
    return x


def all_pairs(
    x: np.ndarray, delays: np.ndarray, repeat: int = 1
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a, b = np.triu_indices(len(x), 1)
    a, b = np.repeat(a, repeat), np.repeat(b, repeat)
    return a, b, np.linalg.norm(x[a] - x[b], axis=1) + delays[a] + delays[b]


@pytest.mark.parametrize(("dim", "model"), [(2, "node"), (2, "common"), (3, "node"), (3, "none")])
def test_exact_ranges_are_recovered(dim: int, model: str) -> None:
    x = layout(8, dim, seed=dim)
    delays = {"node": np.linspace(0.1, 0.4, 8), "common": np.full(8, 0.2), "none": np.zeros(8)}[model]
    a, b, r = all_pairs(x, delays)
    cal = calibrate_network(a, b, r, 8, dim=dim, delays=model)
    want = _to_gauge(x[:, :dim], cal.gauge)
    assert cal.determined.all()
    np.testing.assert_allclose(cal.positions[:, :dim], want, atol=EXACT_M)
    np.testing.assert_allclose(cal.delays, delays, atol=EXACT_M)
    assert not cal.rejected.any()


def test_gauge_nodes_fix_the_frame_and_the_reflection() -> None:
    x = layout(7, 2, seed=4)
    a, b, r = all_pairs(x, np.zeros(7))
    cal = calibrate_network(a, b, r, 7, dim=2, gauge=(3, 5, 1), delays="none")
    assert cal.gauge == (3, 5, 1)
    # Exactly 0 (and not -0.0): the anchors table shows the gauge as it is.
    assert cal.positions[3, :2].tolist() == [0.0, 0.0] and not np.signbit(cal.positions[3, :2]).any()
    assert cal.positions[5, 1] == 0.0 and not np.signbit(cal.positions[5, 1]) and cal.positions[5, 0] > 0
    assert cal.positions[1, 1] > 0  # the reflection the gauge picks
    assert any("reflection" in note for note in cal.notes)
    # The gauge's coordinates have no variance; the others do.
    assert cal.sigma[3, :2].max() == 0.0 and cal.sigma[5, 1] == 0.0 and cal.sigma[0, :2].min() > 0


def test_mirrored_and_moved_scenes_give_the_same_gauge_layout() -> None:
    x = layout(7, 2, seed=5)
    turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    mirrored = x * np.array([-1.0, 1.0, 1.0]) @ turn.T + np.array([3.0, -2.0, 0.0])
    out = []
    for scene in (x, mirrored):
        a, b, r = all_pairs(scene, np.zeros(7))
        out.append(calibrate_network(a, b, r, 7, dim=2, gauge=(0, 1, 2), delays="none").positions)
    np.testing.assert_allclose(out[0], out[1], atol=EXACT_M)


def test_surveyed_points_resolve_the_reflection() -> None:
    x = layout(6, 2, seed=6)
    a, b, r = all_pairs(x, np.zeros(6))
    mirrored = x * np.array([1.0, -1.0, 1.0])
    for survey, reflected in ((x, None), (mirrored, None)):
        cal = calibrate_network(a, b, r, 6, dim=2, delays="none", surveyed=survey)
        np.testing.assert_allclose(cal.positions[:, :2], survey[:, :2], atol=1e-5)
        assert cal.aligned and cal.alignment_rms_m < 1e-5
        # The notes say the layout was moved onto the survey, not that it sits in the gauge.
        assert any("then moved onto the surveyed points" in note for note in cal.notes)
        assert not any("(the mirror image fits the ranges as well)" in note for note in cal.notes)
        del reflected
    flags = {calibrate_network(a, b, r, 6, dim=2, delays="none", surveyed=s).reflected for s in (x, mirrored)}
    assert flags == {True, False}


def test_a_survey_far_off_the_layout_is_warned(caplog: pytest.LogCaptureFixture) -> None:
    """Surveyed points of other nodes (the ids shuffled) fit the layout only metres off: that is warned in
    one line, in the notes and the log, and a survey that fits is not (it was one RMS figure in a note)."""
    x = layout(6, 2, seed=6)
    a, b, r = all_pairs(x, np.zeros(6))
    good = calibrate_network(a, b, r, 6, dim=2, delays="none", surveyed=x)
    assert not any("do not fit the layout" in note for note in good.notes)
    with caplog.at_level(logging.WARNING, logger="uwbswarm.calibration.network"):
        cal = calibrate_network(a, b, r, 6, dim=2, delays="none", surveyed=x[[1, 0, 3, 2, 5, 4]])
    assert cal.alignment_rms_m > 1.0
    said = [note for note in cal.notes if "do not fit the layout" in note]
    assert len(said) == 1 and "other nodes' points, another frame or other units?" in said[0]
    assert [rec.getMessage() for rec in caplog.records] == said


def test_a_bad_link_is_rejected_and_does_not_move_the_nodes() -> None:
    rng = np.random.default_rng(7)
    x = layout(8, 2, seed=7)
    delays = np.full(8, 0.15)
    a, b, r = all_pairs(x, delays, repeat=100)
    r = r + rng.normal(0.0, 0.05, len(r))
    bad = (a == 2) & (b == 5)
    r[bad] += 0.8  # a blocked path: the whole link reads long
    cal = calibrate_network(a, b, r, 8, dim=2, delays="common")
    rejected = {
        (int(i), int(j)) for i, j in zip(cal.link_a[cal.rejected], cal.link_b[cal.rejected], strict=True)
    }
    assert (2, 5) in rejected and len(rejected) == 1
    want = _to_gauge(x[:, :2], cal.gauge)
    err = np.abs(cal.positions[:, :2] - want)
    assert (err <= SIGMAS * cal.sigma[:, :2] + EXACT_M).all()
    assert any("2-5" in note for note in cal.notes)


def test_a_node_with_too_few_links_is_left_out() -> None:
    x = layout(7, 2, seed=8)
    delays = np.linspace(0.1, 0.3, 7)
    a, b, r = all_pairs(x, delays)
    # Node 6 keeps two links: with its delay that is three unknowns for two ranges.
    keep = ~(((a == 6) | (b == 6)) & ~np.isin(np.where(a == 6, b, a), (0, 1)))
    cal = calibrate_network(a[keep], b[keep], r[keep], 7, dim=2, delays="node")
    assert not cal.determined[6] and cal.determined[:6].all()
    assert np.isnan(cal.positions[6]).all() and np.isnan(cal.delays[6])
    assert any("not determined" in note and "6" in note for note in cal.notes)
    want = _to_gauge(x[:6, :2], cal.gauge)
    np.testing.assert_allclose(cal.positions[:6, :2], want, atol=EXACT_M)


def test_a_node_on_two_links_is_flip_ambiguous() -> None:
    x = layout(7, 2, seed=9)
    a, b, r = all_pairs(x, np.zeros(7))
    keep = ~(((a == 6) | (b == 6)) & ~np.isin(np.where(a == 6, b, a), (0, 1)))
    cal = calibrate_network(a[keep], b[keep], r[keep], 7, dim=2, delays="none")
    assert cal.determined[6] and cal.flip_ambiguous[6]
    assert not cal.flip_ambiguous[:6].any()


def test_dimension_is_chosen_from_the_data() -> None:
    rng = np.random.default_rng(10)
    for dim in (2, 3):
        x = layout(8, dim, seed=10 + dim)
        a, b, r = all_pairs(x, np.full(8, 0.2), repeat=20)
        r = r + rng.normal(0.0, 0.03, len(r))
        assert calibrate_network(a, b, r, 8, delays="common").dim == dim


def test_too_few_nodes_and_bad_options_raise() -> None:
    with pytest.raises(GeometryError, match="3 or more"):
        calibrate_network([0], [1], [2.0], 2)
    x = layout(5, 2, seed=11)
    a, b, r = all_pairs(x, np.zeros(5))
    with pytest.raises(ConfigError, match="--dim"):
        calibrate_network(a, b, r, 5, dim=4)
    with pytest.raises(ConfigError, match="gauge"):
        calibrate_network(a, b, r, 5, dim=2, gauge=(0, 0, 1))
    with pytest.raises(ConfigError, match="delay model"):
        calibrate_network(a, b, r, 5, dim=2, delays="per-link")
    # A triangle: 3 links for its 3 side lengths and a delay. Said so (it said "only 0 nodes have 2 links"),
    # and without the delay it is solved.
    a, b, r = all_pairs(layout(3, 2, seed=12), np.zeros(3), repeat=5)
    with pytest.raises(GeometryError, match=r"do not determine 3 of the nodes .* one delay common to every"):
        calibrate_network(a, b, r, 3, dim=2, delays="common")
    assert calibrate_network(a, b, r, 3, dim=2, delays="none").determined.all()


def test_table_wrapper_names_nodes_by_id_and_writes_tables() -> None:
    x = layout(6, 2, seed=12)
    ids = np.array([11, 12, 13, 14, 15, 16])
    a, b, r = all_pairs(x, np.full(6, 0.1))
    inter = InterRangeTable.from_frame(
        pd.DataFrame({"t": np.arange(len(a), dtype=float), "node_a": ids[a], "node_b": ids[b], "range_m": r})
    )
    cal = calibrate_anchors(inter, dim=2, gauge=(14, 12, 16), delays="common")
    assert cal.gauge == (14, 12, 16)
    frame = cal.anchors_frame()
    assert frame["anchor_id"].tolist() == ids.tolist()
    assert {"sigma_x", "sigma_y", "sigma_z"} <= set(frame.columns)
    anchors = Anchors.from_frame(frame)
    assert np.allclose(anchors.positions[3], 0.0, atol=EXACT_M)
    biases = cal.biases()
    np.testing.assert_allclose(biases.bias, 0.1, atol=EXACT_M)
    assert np.isnan(biases.tag).all() and biases.anchor.tolist() == ids.tolist()
    with pytest.raises(ConfigError, match="no range"):
        calibrate_anchors(inter, gauge=(1, 2, 3))
    with pytest.raises(ConfigError, match="--gauge 14,14,16: the gauge needs distinct nodes"):
        calibrate_anchors(inter, gauge=(14, 14, 16))


def test_link_means_take_the_direct_path_mode() -> None:
    rng = np.random.default_rng(13)
    direct = 4.30 + rng.normal(0, 0.02, 120)
    reflected = 4.70 + rng.normal(0, 0.01, 130)  # the larger, tighter mode is a longer path
    r = np.r_[direct, reflected]
    lm = link_means(np.zeros(len(r), int), np.ones(len(r), int), r, 2)
    assert abs(lm.mean[0] - 4.30) < 0.01
    gauss = 3.0 + rng.normal(0, 0.05, 400)
    lm = link_means(np.zeros(400, int), np.ones(400, int), gauss, 2)
    # Beyond 3.5 sigma lie 0.05 % of Gaussian ranges: the mean is the plain mean to a few of 400.
    # Each range left out moves the mean by about 3.5 sigma / 400.
    assert lm.n[0] >= 397 and abs(lm.mean[0] - gauss.mean()) <= (401 - lm.n[0]) * 4.0 * 0.05 / 400


def test_link_means_of_quantised_ranges_keep_their_spread() -> None:
    rng = np.random.default_rng(14)
    # 250 ranges of sigma 0.018 m on a 1/64 m grid (the TIERS bags): a third of them share one value.
    true = 3.2
    r = np.round((true + rng.normal(0.0, 0.018, 250)) * 64.0) / 64.0
    lm = link_means(np.zeros(250, int), np.ones(250, int), r, 2)
    # Rounding adds quantum² / 12 to the variance: the spread is that of the rounded ranges, not a floor.
    assert 0.015 <= lm.spread[0] <= 0.024
    assert lm.n[0] >= 245
    assert abs(lm.mean[0] - true) <= 4.0 * lm.std_error[0]


def test_covariance_aligned_to_surveyed_points_is_the_surveyed_frames() -> None:
    """Aligned onto four surveyed nodes, a layout's errors are measured from the survey, not the solve's
    gauge: the gauge nodes' sigmas are no longer 0, and each node's error against its true place has a
    mean squared Mahalanobis length near its 2 degrees of freedom (40 seeded calibrations)."""
    rng = np.random.default_rng(0)
    x = rng.uniform(0.0, 10.0, (7, 2))
    a, b = np.triu_indices(7, 1)
    aa, bb = np.repeat(a, 20), np.repeat(b, 20)
    surveyed = np.full((7, 3), np.nan)
    surveyed[:4] = np.c_[x[:4], np.zeros(4)]
    d2 = []
    for seed in range(40):
        r = np.linalg.norm(x[aa] - x[bb], axis=1) + np.random.default_rng(seed).normal(0.0, 0.05, len(aa))
        cal = calibrate_network(aa, bb, r, 7, dim=2, delays="none", surveyed=surveyed)
        assert (cal.sigma[:, :2] > 0.001).all()  # 0.004-0.011 m; the gauge nodes had 0
        e = cal.positions[:, :2] - x
        d2.append(np.einsum("ni,nij,nj->n", e, np.linalg.inv(cal.covariance[:, :2, :2]), e))
    mean = np.mean(d2, axis=0)
    assert 1.2 < mean[:4].mean() < 3.5 and 1.2 < mean[4:].mean() < 3.5, mean  # 2.95 and 2.48
    # Surveyed at heights of their own, the 2-D layout is placed at their mean height, and each node's
    # sigma_z is their scatter about it (it was empty: a height known exactly).
    surveyed[:4, 2] = [0.10, 0.16, 0.20, 0.14]
    cal = calibrate_network(aa, bb, r, 7, dim=2, delays="none", surveyed=surveyed)
    np.testing.assert_allclose(cal.positions[:, 2], 0.15)
    np.testing.assert_allclose(cal.sigma[:, 2], np.std([0.10, 0.16, 0.20, 0.14], ddof=1))
