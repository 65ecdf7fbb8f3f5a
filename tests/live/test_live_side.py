"""Live fixes over coplanar anchors: one horizontal plane means tags above it, unless --side says so."""

from __future__ import annotations

import numpy as np
import pytest

from uwbswarm.live.config import EstimatorConfig, TrackMode
from uwbswarm.live.estimate import Estimator

PLATFORM = np.array([[2.7, 2.4, 0.2], [3.75, 2.4, 0.2], [3.75, 3.3, 0.2], [2.7, 3.3, 0.2]])  # 4 responders


def _fixes(config: EstimatorConfig, z: float) -> list[tuple[np.ndarray, str]]:
    rng = np.random.default_rng(2)
    est = Estimator(PLATFORM, config)
    out = []
    for t in 0.05 * np.arange(100):
        p = np.array([3.2 + np.cos(t), 2.8 + np.sin(t), z])
        r = np.linalg.norm(p - PLATFORM, axis=1) + rng.normal(0.0, 0.02, 4)
        (fix,), _, _ = est.estimate(np.array([5]), r[None], t_arrival=t)
        out.append((np.asarray(fix.position), fix.status))
    return out


@pytest.mark.parametrize("track", [TrackMode.NONE, TrackMode.EKF])
def test_horizontal_plane_defaults_to_above(track: TrackMode) -> None:
    est = Estimator(PLATFORM, EstimatorConfig(track=track))
    assert est.side is not None and est.side.value == "above" and est.side_is_default
    fixes = _fixes(EstimatorConfig(track=track), z=1.7)[10:]
    assert all(status == "OK" for _, status in fixes)
    assert all(p[2] > 1.0 for p, _ in fixes)


def test_stated_side_below_and_a_tilted_plane_has_no_default() -> None:
    below = _fixes(EstimatorConfig(track=TrackMode.NONE, side="below"), z=-1.3)[10:]
    assert all(status == "OK" and p[2] < -0.5 for p, status in below)
    tilted = PLATFORM.copy()
    tilted[:, 2] = tilted[:, 0]  # a 45 degree plane
    est = Estimator(tilted, EstimatorConfig(track=TrackMode.NONE))
    assert est.side is None and not est.side_is_default
    r = np.linalg.norm(np.array([3.0, 2.9, 1.0]) - tilted, axis=1)
    (fix,), _, _ = est.estimate(np.array([5]), r[None], t_arrival=0.0)
    assert fix.status == "AMBIGUOUS"


@pytest.mark.parametrize("track", [TrackMode.NONE, TrackMode.EKF])
def test_tripod_anchors_take_the_tag_above_them_live(track: TrackMode) -> None:
    """Floor anchors 0-0.12 m apart in height: no solver sees a mirror, yet the one below fits the ranges
    within their noise. Live applies the same side prior as the offline pipeline."""
    tripods = np.array([[0, 0, 0], [10, 0, 0.08], [10, 10, 0.03], [0, 10, 0.12]], dtype=float)
    est = Estimator(tripods, EstimatorConfig(track=track))
    assert est.side is None  # not coplanar to the solvers
    rng = np.random.default_rng(5)
    below = 0
    for t in 0.05 * np.arange(200):
        p = np.array([5 + 3 * np.cos(0.3 * t), 5 + 2 * np.sin(0.3 * t), 2.0])
        r = np.linalg.norm(p - tripods, axis=1) + rng.normal(0.0, 0.1, 4)
        (fix,), _, _ = est.estimate(np.array([1]), r[None], t_arrival=t)
        if fix.status == "OK":
            below += int(np.asarray(fix.position)[2] < 0)
    assert below == 0
