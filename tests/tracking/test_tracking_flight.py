"""Whole-flight robust smoothing with bias self-calibration: simulation, the Zhang 2025 outdoor flights."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.io as sio
from tracking_scenes import BOX

from uwbswarm.errors import ConfigError, GeometryError
from uwbswarm.estimate import Status
from uwbswarm.solvers import solve
from uwbswarm.tracking import stale_mask, track_flight

#: The issue's figures for the best pipeline in the authors' metric (25 % below robust per-fix solvers).
ZHANG_TARGET_M = {"Flying_straight": 0.37, "Flying_climb": 0.47}


def _metric(x: np.ndarray, truth: np.ndarray) -> float:
    """The authors' per-sample sqrt(|e|^2 / 3), averaged."""
    return float(np.mean(np.sqrt(np.sum((x - truth) ** 2, axis=-1) / 3)))


def _simulated_flight(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """30 points x 3 UAVs x 2 channels: device offsets, 20 % stale repeats, 5 % NLOS outliers."""
    rng = np.random.default_rng(seed)
    n, k, c = 30, 3, 2
    s = np.linspace(0, 1, n)[:, None, None]
    start = np.array([[3.0, 5.0, 2.0], [3.0, 8.0, 2.5], [4.0, 11.0, 3.0]])
    truth = start + s * np.array([12.0, 2.0, 3.0]) + 0.3 * np.sin(6 * s)
    anchor_bias = rng.normal(0, 0.1, (c, 8))
    tag_bias = rng.normal(0, 0.1, (c, k))
    d = np.linalg.norm(truth[:, :, None, None, :] - BOX[None, None, None], axis=-1)
    r = d + anchor_bias[None, None] + tag_bias.T[None, :, :, None] + rng.normal(0, 0.1, d.shape)
    nlos = rng.random(r.shape) < 0.05
    r[nlos] += rng.uniform(1.0, 4.0, int(nlos.sum()))
    r = np.round(r, 2)  # centimetre quantisation, as the LinkTrack reports
    stale = rng.random(r.shape) < 0.2
    for e in range(1, n):
        r[e][stale[e]] = r[e - 1][stale[e]]
    return r, truth, anchor_bias, tag_bias


def test_flight_smoother_beats_per_epoch_fixes_on_simulated_flight() -> None:
    r, truth, anchor_bias, _tag_bias = _simulated_flight(7)
    n, k, c, m = r.shape
    fixes = solve(np.tile(BOX, (c, 1)), r.reshape(n, k, c * m), method="robust", loss="cauchy").positions
    track = track_flight(BOX, r)
    assert _metric(track.positions, truth) < 0.6 * _metric(fixes, truth)
    stacked = track_flight(BOX, r.reshape(n, k, c * m), covariance=False)
    np.testing.assert_allclose(stacked.positions, track.positions, atol=1e-9)
    assert track.stale.mean() > 0.15 and track.velocities.shape == (n, k, 3)
    assert np.isfinite(track.covariance).all()
    # The offsets are recovered up to the gauge (a constant shared by anchors and tags)
    est = track.anchor_bias - track.anchor_bias.mean()
    ref = anchor_bias - anchor_bias.mean()
    assert np.corrcoef(est.ravel(), ref.ravel())[0, 1] > 0.5


def test_a_point_without_ranges_is_predicted_not_ok() -> None:
    r, _truth, _a, _t = _simulated_flight(8)
    r[12, 1] = r[11, 1]  # UAV 1's whole frame at point 12 repeats point 11's: every range stale
    r[20, 2] = np.nan  # UAV 2 heard nothing at point 20
    status = track_flight(BOX, r).to_estimates(np.arange(r.shape[0]), [1, 2, 3]).status
    assert status[12, 1] == Status.PREDICTED and status[20, 2] == Status.PREDICTED
    assert (status[11, 1], status[19, 2]) == (Status.OK, Status.OK)


def test_flight_relaxes_a_motion_prior_the_ranges_contradict() -> None:
    """Scattered survey points, one epoch each, 10 m apart: the default prior would pull each towards its
    neighbours (4 m off, with its own inflated range scale hiding it); the smoother relaxes q instead."""
    rng = np.random.default_rng(4)
    points = rng.uniform([1, 1, 1], [15, 11, 7], (40, 1, 3))
    r = np.linalg.norm(points[:, :, None] - BOX, axis=-1) + rng.normal(0, 0.1, (40, 1, 8))
    track = track_flight(BOX, r)
    assert track.q > 1.0 and track.range_scale < 0.2
    assert _metric(track.positions, points) < 0.2
    # A flight that moves as the prior allows keeps it.
    flown, _truth, _, _ = _simulated_flight(7)
    assert track_flight(BOX, flown, covariance=False).q == 1.0


def test_a_point_in_its_mirror_valley_is_started_again_from_its_neighbours() -> None:
    """The first point's ranges to three anchors read as from its mirror across the vertical plane of four
    others: the per-epoch robust fix then lies 16 m off, where seven of its eight ranges fit, and the motion
    prior cannot pull it across. (It said OK there.) Started again from its neighbours' line, the flight's
    cost falls and the point is where it flew."""
    normal = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)  # the plane of anchors 2, 4, 6, 8
    for n, seed in ((30, 0), (30, 1), (30, 2), (4, 0), (3, 1)):  # short flights too: the jump is their median
        rng = np.random.default_rng(seed)
        truth = (np.array([3.3, 5.4, 2.0]) + np.linspace(0, 1, 30)[:n, None] * [10.0, 2.0, 1.0])[:, None]
        r = np.linalg.norm(truth[:, :, None] - BOX[None, None], axis=-1) + rng.normal(0, 0.1, (n, 1, 8))
        mirror = truth[0, 0] - 2 * ((truth[0, 0] - BOX[1]) @ normal) * normal
        r[0, 0, [0, 4, 6]] = np.linalg.norm(mirror - BOX[[0, 4, 6]], axis=1)
        start = solve(BOX, r[0], method="robust", loss="cauchy").positions[0]
        assert np.linalg.norm(start - mirror) < 0.5  # the per-epoch fix is in the mirror's valley
        track = track_flight(BOX, r[:, :, None, :])
        assert np.linalg.norm(track.positions[0, 0] - truth[0, 0]) < 0.5, track.positions[0, 0]
        assert np.linalg.norm(track.positions[1:] - truth[1:], axis=-1).max() < 0.5


def test_stale_mask_finds_exact_repeats() -> None:
    r = np.array([[1.0, 2.0], [1.0, 2.5], [1.2, 2.5], [np.nan, 2.5]])
    np.testing.assert_array_equal(stale_mask(r), [[0, 0], [1, 0], [0, 1], [0, 1]])


def test_flight_bad_inputs() -> None:
    r = np.full((4, 2, 8), 10.0)
    with pytest.raises(GeometryError, match="ranges have shape"):
        track_flight(BOX, np.ones((4, 2, 7)))
    with pytest.raises(GeometryError, match="times have shape"):
        track_flight(BOX, r, times=np.array([0.0, 2.0, 1.0, 3.0]))
    with pytest.raises(ConfigError, match="bias model"):
        track_flight(BOX, r, bias="tag")
    with pytest.raises(ConfigError, match="bias_sigma"):
        track_flight(BOX, r, bias_sigma=0.0)


def _load_zhang(root: Path, flight: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    env = root / "Environment0"
    anchors = sio.loadmat(env / "Anchors.mat")["Anchors"].astype(np.float64).T / 100.0
    planned = np.stack(
        [
            sio.loadmat(env / f"Flying_path/{flight}/Position_UAV{u}.mat")[f"Position_UAV{u}"].T
            for u in range(1, 8)
        ],
        axis=1,
    )
    ranges = np.empty((30, 7, 4, 8))
    for i in range(30):
        for c, ch in enumerate(range(2, 6)):
            path = root / f"Raw_data/Environment0/{flight}/Flying_point{i + 1}/Distance_Anchor_Label"
            dis = sio.loadmat(path / f"Dis_anchor_label_ch{ch}.mat")[f"Dis_anchor_label_ch{ch}"].astype(
                np.float64
            )
            ranges[i, :, c] = np.where(dis > 0, dis, np.nan).T / 100.0  # cm -> m; row anchor, col UAV
    return anchors, ranges, planned


@pytest.mark.parametrize("flight", ["Flying_straight", "Flying_climb"])
def test_zhang_outdoor_flights_reach_the_target(zhang_root: Path, flight: str) -> None:
    anchors, ranges, planned = _load_zhang(zhang_root, flight)
    track = track_flight(anchors, ranges, covariance=False)
    assert _metric(track.positions, planned) <= ZHANG_TARGET_M[flight]
