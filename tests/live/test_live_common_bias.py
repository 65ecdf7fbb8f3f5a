"""Live measures the bias common to a tag's links as it runs, where the anchors determine it."""

from __future__ import annotations

import numpy as np
import pytest

from quality_scene import BOX, loop
from uwbswarm.estimate import COMMON_BIAS_MEAN_M, COMMON_BIAS_SIGMA_M
from uwbswarm.live.config import EstimatorConfig, TrackMode
from uwbswarm.live.estimate import Estimator
from uwbswarm.ranging.common_bias import OnlineCommonBias

PLATE = np.array([[0, 0, 0.21], [1, 0, 0.21], [1, 0.9, 0.21], [0, 0.9, 0.21]], dtype=float)


def _flight(config: EstimatorConfig, bias: float, seed: int = 3) -> tuple[Estimator, np.ndarray]:
    """One tag on the loop, 20 Hz frames of the 8 anchors for 30 s, noise 0.1 m, every range ``bias``
    long; the estimator and the 3-D errors of the last 20 s."""
    rng = np.random.default_rng(seed)
    link = rng.normal(0.0, 0.05, len(BOX))
    est = Estimator(BOX, config)
    errors = []
    for t in 0.05 * np.arange(600):
        p = loop(np.array(t))
        r = np.linalg.norm(p - BOX, axis=1) + bias + link + rng.normal(0.0, 0.1, len(BOX))
        (fix,), _, _ = est.estimate(np.array([4]), r[None], t_arrival=t)
        if t >= 10:
            errors.append(np.linalg.norm(np.asarray(fix.position) - p))
    return est, np.array(errors)


@pytest.mark.parametrize("track", [TrackMode.NONE, TrackMode.EKF])
def test_a_bias_the_anchors_determine_is_measured_and_taken_off(track: TrackMode) -> None:
    est, errors = _flight(EstimatorConfig(track=track), 0.4)
    assert est.common_bias is not None
    bias, sd, share = est.common_bias.standing()[4]
    assert abs(bias - 0.4) < 3 * sd + 0.02 and sd < 0.1 and share >= 0.75, (bias, sd, share)
    stated, unmeasured = _flight(EstimatorConfig(track=track, tag_bias=0.0), 0.4)
    assert stated.common_bias is None
    rmse = float(np.sqrt(np.mean(errors**2)))
    assert rmse < 0.6 * float(np.sqrt(np.mean(unmeasured**2))), rmse


def test_unbiased_radios_measure_about_nothing() -> None:
    est, errors = _flight(EstimatorConfig(track=TrackMode.EKF), 0.0)
    assert est.common_bias is not None
    bias, sd, _ = est.common_bias.standing()[4]
    assert abs(bias) < 3 * sd + 0.02
    _, plain = _flight(EstimatorConfig(track=TrackMode.EKF, tag_bias=0.0), 0.0)
    assert np.sqrt(np.mean(errors**2)) < 1.2 * np.sqrt(np.mean(plain**2))


def test_online_bias_over_a_plate_keeps_the_prior() -> None:
    """Four coplanar anchors on a rectangle do not separate a bias from a move: its prior mean stays."""
    online = OnlineCommonBias(
        PLATE, prior_mean=COMMON_BIAS_MEAN_M, prior_sigma=COMMON_BIAS_SIGMA_M, link_sigma=0.1
    )
    rng = np.random.default_rng(1)
    t = 0.2 * np.arange(100)
    p = np.stack([0.5 + 2 * np.cos(0.2 * t), 0.45 + 2 * np.sin(0.2 * t), 1.2 + 0 * t], axis=1)
    r = np.linalg.norm(p[:, None] - PLATE, axis=2) + 0.4 + rng.normal(0.0, 0.05, (100, 4))
    online.add(np.full(100, 9), p, r - COMMON_BIAS_MEAN_M, 0.05)
    assert online.standing() == {}
    assert online.bias([9])[0] == pytest.approx(COMMON_BIAS_MEAN_M, abs=0.01)
    assert online.sigma([9]).tolist() == [COMMON_BIAS_SIGMA_M]


def test_online_bias_recovers_exact_residuals_and_refits_only_every_refresh() -> None:
    online = OnlineCommonBias(BOX, prior_mean=0.0, prior_sigma=0.25, link_sigma=0.0, refresh=10)
    t = 0.2 * np.arange(30)
    p = loop(t)
    r = np.linalg.norm(p[:, None] - BOX, axis=2) + 0.3  # fixes at the truth, every range 0.3 m long
    online.add(np.full(9, 2), p[:9], r[:9], 0.1)
    assert online.standing() == {}  # the 10th fix refits
    online.add(np.full(21, 2), p[9:], r[9:], 0.1)
    bias, _, share = online.standing()[2]
    assert bias == pytest.approx(0.3 * share, abs=0.01) and share > 0.95
    # Tags due together refit one per call.
    online.add(np.repeat([7, 8], 10), np.tile(p[:10], (2, 1)), np.tile(r[:10], (2, 1)), 0.1)
    assert 7 in online.standing() and 8 not in online.standing()
    online.add(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 8)), 0.1)
    assert 8 in online.standing()
    # NaN fixes are not taken; a tag the estimator never saw keeps the prior.
    online.add(np.array([5]), np.full((1, 3), np.nan), r[:1], 0.1)
    assert 5 not in online.standing() and online.bias([5]).tolist() == [0.0]


def test_tag_tag_ranges_lose_the_mean_of_their_two_tags_biases(monkeypatch: pytest.MonkeyPatch) -> None:
    """With tag-tag ranges the common bias is still measured from each tag's anchor ranges alone (as
    offline), taken off them, and the mean of two tags' biases comes off their tag-tag range."""
    est = Estimator(PLATE, EstimatorConfig(track=TrackMode.EKF))
    assert est.common_bias is not None
    # Two tags with biases of their own (as measured), so that their mean differs from either.
    own = {4: 0.1, 5: 0.3}
    monkeypatch.setattr(
        type(est.common_bias), "bias", lambda self, ids: np.array([own[int(i)] for i in np.atleast_1d(ids)])
    )
    r = np.linalg.norm(np.array([0.5, 0.45, 1.2]) - PLATE, axis=1) + 0.3
    seen: list[tuple[tuple[int, int, float], ...]] = []
    track = est._track

    def spy(*args: object) -> object:
        seen.append(args[-1])  # type: ignore[arg-type]
        return track(*args)  # type: ignore[arg-type]

    est._track = spy  # type: ignore[method-assign]
    fixes, _, _ = est.estimate(np.array([4, 5]), np.stack([r, r]), t_arrival=0.0, peers=((4, 5, 1.0),))
    assert est.common_bias is not None  # still measured
    assert fixes[0].ranges[0] == pytest.approx(r[0] - 0.1)
    assert seen and seen[0][0][2] == pytest.approx(1.0 - 0.2)  # the mean of 0.1 and 0.3


def test_non_flat_anchors_start_at_zero_and_keep_the_prior_mean_after() -> None:
    online = OnlineCommonBias(BOX, prior_mean=0.2, prior_sigma=0.25, link_sigma=0.1, start=0.0, refresh=5)
    assert online.bias([3]).tolist() == [0.0]  # before the first refit
    plate = OnlineCommonBias(PLATE, prior_mean=0.2, prior_sigma=0.25, link_sigma=0.1)
    assert plate.bias([3]).tolist() == [0.2]  # start defaults to the prior mean


def test_live_names_an_anchor_whose_residuals_scatter_as_solve_does() -> None:
    est = Estimator(BOX, EstimatorConfig(track=TrackMode.EKF))
    assert est._noise is not None
    rng = np.random.default_rng(3)
    m = len(BOX)
    links = np.tile(np.arange(m), 200)  # one tag (id 0): link = anchor
    resid = rng.normal(0.0, 0.05, links.size) * np.where(links == 2, 6.0, 1.0)  # anchor 2 surveyed off
    est._noise.add(links, resid)
    ids = np.arange(1, m + 1)
    said = est.anchor_misfits(ids)
    assert len(said) == 1 and said[0].startswith("the ranges of anchor(s) 3 (")
    assert (
        Estimator(
            BOX, EstimatorConfig(track=TrackMode.EKF, sigma_m=0.1, estimate_sigma=False)
        ).anchor_misfits(ids)
        == []
    )
