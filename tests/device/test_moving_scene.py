"""The built-in moving scene: geometry, smoothness, determinism and noise."""

from __future__ import annotations

import numpy as np
import pytest

from uwbswarm.device.scene import MAX_TAGS, ZHANG_OUTDOOR_ANCHORS_M, MovingScene
from uwbswarm.errors import ConfigError

ATOL_M = 1e-9
# A central difference on a 1 ms step is accurate to ~1e-6 m/s on these slow loops.
VEL_ATOL_MPS = 1e-5
# Closest two tags may come, metres, for any K up to 30 (keeps the scene physically sensible).
MIN_SEPARATION_M = 0.5


def test_anchor_box_is_the_zhang_outdoor_box() -> None:
    assert ZHANG_OUTDOOR_ANCHORS_M.shape == (8, 3)
    np.testing.assert_array_equal(ZHANG_OUTDOOR_ANCHORS_M[4:, :2], ZHANG_OUTDOOR_ANCHORS_M[:4, :2])
    np.testing.assert_array_equal(ZHANG_OUTDOOR_ANCHORS_M[4:, 2], 7.9)
    assert ZHANG_OUTDOOR_ANCHORS_M.max(axis=0).tolist() == [18.0, 12.0, 7.9]


@pytest.mark.parametrize("n_tags", [1, 4, 7, MAX_TAGS])
def test_tags_stay_inside_the_box_and_apart(n_tags: int) -> None:
    scene = MovingScene(n_tags=n_tags)
    t = np.linspace(0.0, scene.period_s, 801)
    pos = scene.positions(t)
    assert pos.shape == (t.size, n_tags, 3)
    lo = ZHANG_OUTDOOR_ANCHORS_M.min(axis=0) + scene.margin_m
    hi = ZHANG_OUTDOOR_ANCHORS_M.max(axis=0) - scene.margin_m
    assert np.all(pos >= lo - ATOL_M) and np.all(pos <= hi + ATOL_M)
    if n_tags > 1:
        gaps = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=-1)
        gaps[:, np.arange(n_tags), np.arange(n_tags)] = np.inf
        assert gaps.min() > MIN_SEPARATION_M


def test_velocity_is_the_derivative_of_position() -> None:
    scene = MovingScene(n_tags=5)
    t = np.array([0.0, 3.3, 17.0])
    h = 1e-3
    numeric = (scene.positions(t + h) - scene.positions(t - h)) / (2 * h)
    np.testing.assert_allclose(scene.velocities(t), numeric, atol=VEL_ATOL_MPS)


def test_true_ranges_are_distances() -> None:
    scene = MovingScene(n_tags=3)
    t = np.array([1.0, 2.0])
    expect = np.linalg.norm(scene.positions(t)[:, :, None] - ZHANG_OUTDOOR_ANCHORS_M, axis=-1)
    np.testing.assert_allclose(scene.true_ranges(t), expect, atol=ATOL_M)


def test_noise_is_seeded_and_has_the_stated_spread() -> None:
    scene = MovingScene(n_tags=4, noise_std_m=0.1)
    t = np.linspace(0.0, 10.0, 500)
    a = scene.measure(t, np.random.default_rng(7))
    b = scene.measure(t, np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)
    err = a - scene.true_ranges(t)
    # 16000 samples: the sample std is within a few percent of 0.1 m
    assert err.std() == pytest.approx(0.1, rel=0.05)
    assert abs(err.mean()) < 0.01


def test_zero_noise_gives_true_ranges() -> None:
    scene = MovingScene(n_tags=2, noise_std_m=0.0)
    t = np.array([0.5])
    np.testing.assert_array_equal(scene.measure(t, np.random.default_rng(0)), scene.true_ranges(t))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_tags": 0}, "n_tags is 0"),
        ({"n_tags": 31}, "n_tags is 31"),
        ({"noise_std_m": -1.0}, "noise_std_m"),
        ({"period_s": 0.0}, "period_s"),
        ({"anchors_m": np.zeros((8, 2))}, r"shape \(8, 2\)"),
        ({"anchors_m": np.zeros((8, 3))}, "too small"),
    ],
)
def test_bad_scene_parameters(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        MovingScene(**kwargs)  # type: ignore[arg-type]
