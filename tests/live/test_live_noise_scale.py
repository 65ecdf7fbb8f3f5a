"""The live estimator measures the range noise scale as it runs, and its 95 % regions then hold."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from quality_scene import BOX, loop
from uwbswarm.estimate import OnlineNoiseScale, noise_scale
from uwbswarm.live.config import EstimatorConfig, TrackMode
from uwbswarm.live.estimate import Estimator


def _run(config: EstimatorConfig, seed: int, sigma: float = 0.25) -> tuple[Estimator, int, int]:
    """One tag, 20 Hz frames of all 8 anchors for 30 s, noise ``sigma`` and biases from the stated priors;
    returns the estimator and how many OK fixes of the last 20 s lie inside their 95 % region, of how many."""
    rng = np.random.default_rng(seed)
    bias = rng.normal(0.0, 0.25) + rng.normal(0.0, 0.1, len(BOX))
    est = Estimator(BOX, config)
    inside = count = 0
    for t in 0.05 * np.arange(600):
        p = loop(np.array(t))
        r = np.linalg.norm(p - BOX, axis=1) + bias + rng.normal(0.0, sigma, len(BOX))
        (fix,), _, _ = est.estimate(np.array([1]), r[None], t_arrival=t)
        if t < 10 or fix.status != "OK":
            continue
        e = np.asarray(fix.position) - p
        d2 = float(e @ np.linalg.solve(np.asarray(fix.covariance), e))
        inside += d2 <= chi2.ppf(0.95, 3)
        count += 1
    return est, inside, count


@pytest.mark.parametrize("track", [TrackMode.NONE, TrackMode.EKF])
def test_live_scale_is_measured_and_regions_hold(track: TrackMode) -> None:
    """The prior says 0.1 m, the ranges have 0.25 m: the scale found is within 10 % (in the median over runs;
    the misfit of biased links adds to it) and the 95 % regions hold 85-99 % of the fixes."""
    inside = count = 0
    ratios = []
    for seed in range(8):
        est, k, n = _run(EstimatorConfig(track=track), seed)
        assert est.sigma_measured
        ratios.append(est.sigma_m / 0.25)
        inside, count = inside + k, count + n
    assert abs(np.median(ratios) - 1) < 0.1 and 0.8 < min(ratios) and max(ratios) < 1.4, ratios
    assert count > 2000 and 0.85 <= inside / count <= 0.99, inside / count
    # A stated sigma stays: the same run at the prior claims far too much.
    est, k, n = _run(EstimatorConfig(track=track, estimate_sigma=False, bias_sigma=(0.0, 0.0)), 0)
    assert not est.sigma_measured and est.sigma_m == 0.1
    assert k / n < 0.6


def test_online_scale_matches_the_batch_statistic() -> None:
    rng = np.random.default_rng(5)
    links = np.repeat(np.arange(8), 300)
    resid = rng.normal(0.0, 0.15, links.size) + rng.normal(0.0, 0.5, 8)[links]  # per-link offsets
    resid[::41] += 3.0  # outliers
    few = OnlineNoiseScale(0.1)
    few.add(links[:10], resid[:10])
    assert few.sigma == 0.1 and not few.measured  # too few residuals: the prior stands
    online = OnlineNoiseScale(0.1, window=300)
    online.add(links, resid)
    online.add(links[:1], [np.nan])  # NaN is ignored
    want = noise_scale(resid, links)
    assert online.measured and want is not None and online.sigma == pytest.approx(want, rel=1e-12)
    assert abs(online.sigma / 0.15 - 1) < 0.1


def test_online_scale_forgets_beyond_its_window() -> None:
    """A change of noise shows within one window of residuals."""
    rng = np.random.default_rng(1)
    online = OnlineNoiseScale(0.1, window=100, refresh=20)
    links = np.repeat(np.arange(4), 100)
    online.add(links, rng.normal(0.0, 0.05, links.size))
    assert abs(online.sigma / 0.05 - 1) < 0.15
    online.add(links, rng.normal(0.0, 0.3, links.size))
    assert abs(online.sigma / 0.3 - 1) < 0.15


def test_live_learns_the_process_noise_unless_it_is_stated() -> None:
    """Tracking with no stated q learns each tag's from its latest ranges (after the first refresh), and says
    it; a stated q is kept."""
    est, _, _ = _run(EstimatorConfig(track=TrackMode.EKF), 1)
    learned = est.learned_q()
    assert set(learned) == {1}
    assert est._tracks is not None and est._tracks.q_tags[0] == learned[1] != 1.0
    stated, _, _ = _run(EstimatorConfig(track=TrackMode.EKF, accel_psd=2.0), 1)
    assert stated.q_learner is None and stated.learned_q() == {}
    assert stated._tracks is not None and stated._tracks.q_tags[0] == 2.0


def test_live_floor_takes_the_level_scatter_of_an_anchor_surveyed_off_its_place() -> None:
    """Four anchors, one surveyed 1.5 m off (as ``solve``'s test): its range error changes as the tag moves.
    The live EKF measures the links' level scatter from its probes' residuals, its floor takes it, and the
    95 % regions hold (at the 0.1 m prior they held 73 %); the summary says so. Stated, the prior stands."""
    from uwbswarm.live.pipeline import Pipeline

    surveyed = BOX[:4].copy()
    surveyed[1] += [0.9, 1.2, 0.0]

    def run(config: EstimatorConfig) -> tuple[Estimator, float]:
        rng = np.random.default_rng(7)
        est = Estimator(surveyed, config)
        inside = count = 0
        for t in 0.05 * np.arange(1200):
            p = loop(np.array(t))
            r = np.linalg.norm(p - BOX[:4], axis=1) + rng.normal(0.0, 0.1, 4)
            (fix,), _, _ = est.estimate(np.array([1]), r[None], t_arrival=t)
            if t < 10 or fix.status != "OK":
                continue
            e = np.asarray(fix.position) - p
            inside += float(e @ np.linalg.solve(np.asarray(fix.covariance), e)) <= chi2.ppf(0.95, 3)
            count += 1
        assert count > 700
        return est, inside / count

    est, measured = run(EstimatorConfig(track=TrackMode.EKF))
    assert est.link_sigma_measured and 0.12 < est.link_sigma < 0.4, est.link_sigma
    assert measured >= 0.9, measured
    pipeline = Pipeline([], None, EstimatorConfig())
    pipeline._estimator, pipeline.anchor_ids = est, np.arange(1, 5)
    assert any(
        "levels (over each 2 s) scatter" in n and "off its surveyed place" in n for n in pipeline.notes
    )
    stated, prior = run(EstimatorConfig(track=TrackMode.EKF, estimate_link_sigma=False))
    assert not stated.link_sigma_measured and stated.link_sigma == 0.1
    assert prior < measured - 0.1, (prior, measured)
