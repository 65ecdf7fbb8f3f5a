"""Range error models: each stage's statistics, composition, seeding and bad parameters."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uwbswarm.errors import ConfigError
from uwbswarm.ranging.models import (
    Chain,
    ChannelBias,
    DistanceBias,
    DistanceNoise,
    Dropout,
    GaussianNoise,
    LinkBias,
    MaxRange,
    Nlos,
    Quantise,
    RangeErrorModel,
    StaleRepeat,
    TwrClockError,
)
from uwbswarm.ranging.zhang import ZHANG_CHANNELS, ZHANG_LINK_PARAMS, ZhangEnvironment, zhang_error_model

N = 20000
REL_TOL = 0.05  # relative tolerance of sampled moments at N = 20000
PROB_TOL = 0.01


def rng() -> np.random.Generator:
    return np.random.default_rng(42)


def test_gaussian_sigma() -> None:
    e = GaussianNoise(0.1).apply(np.full(N, 10.0), rng()) - 10.0
    assert e.std() == pytest.approx(0.1, rel=REL_TOL)
    assert abs(e.mean()) < 0.005


def test_distance_noise_grows_with_distance() -> None:
    model = DistanceNoise(0.02, 0.01)
    near = model.apply(np.full(N, 1.0), rng()) - 1.0
    far = model.apply(np.full(N, 20.0), rng()) - 20.0
    assert near.std() == pytest.approx(0.03, rel=REL_TOL)
    assert far.std() == pytest.approx(0.22, rel=REL_TOL)


def test_channel_and_distance_bias() -> None:
    cb = ChannelBias(((2, 0.1), (5, -0.2)), default_m=0.05)
    assert cb.apply([3.0], rng(), channel=5)[0] == pytest.approx(2.8)
    assert cb.apply([3.0], rng(), channel=4)[0] == pytest.approx(3.05)
    assert DistanceBias(0.1, 0.01).apply([10.0], rng())[0] == pytest.approx(10.2)


def test_nlos_bias_is_positive_and_mask_respected() -> None:
    model = Nlos(probability=0.0, shape=2.0, scale_m=0.2, offset_m=0.1)
    true = np.full(N, 5.0)
    mask = np.zeros(N, dtype=bool)
    mask[: N // 2] = True
    out = model.apply(true, rng(), nlos=mask)
    assert np.all(out[: N // 2] > 5.1)
    np.testing.assert_array_equal(out[N // 2 :], 5.0)
    assert (out[: N // 2] - 5.0).mean() == pytest.approx(model.mean_bias_m, rel=REL_TOL)
    share = np.mean(Nlos(0.3, 1.0, 0.5).apply(true, rng()) > 5.0)
    assert share == pytest.approx(0.3, abs=PROB_TOL)


def test_dropout_maxrange_nan() -> None:
    out = Dropout(0.25).apply(np.full(N, 3.0), rng())
    assert np.isnan(out).mean() == pytest.approx(0.25, abs=PROB_TOL)
    out = MaxRange(10.0).apply([5.0, 15.0], rng())
    assert out[0] == 5.0 and np.isnan(out[1])


def test_stale_repeats_previous_epoch_per_link() -> None:
    true = np.arange(1.0, 1.0 + N).reshape(N // 4, 4)
    out = StaleRepeat(0.2).apply(true, rng())
    same = out[1:] == out[:-1]
    assert same.mean() == pytest.approx(0.2, abs=PROB_TOL)
    np.testing.assert_array_equal(out[0], true[0])
    # A stale value is always one that was reported earlier on the same link.
    assert np.all(out <= true)


def test_quantise_to_cm_and_clip() -> None:
    out = Quantise().apply([1.234, 0.004, 2.0], rng())
    np.testing.assert_allclose(out, [1.23, 0.0, 2.0], atol=1e-12)
    noisy = Chain((GaussianNoise(1.0), Quantise())).apply(np.zeros(100), rng())
    assert np.all(noisy >= 0)


def test_link_bias_constant_over_epochs() -> None:
    out = LinkBias(0.5).apply(np.full((50, 8), 4.0), rng())
    np.testing.assert_allclose(out, np.broadcast_to(out[0], out.shape))
    assert np.std(out[0]) > 0


def test_chain_composes_in_order_and_is_seeded() -> None:
    chain = Chain((GaussianNoise(0.1),)).then(Quantise(0.01), Dropout(0.1))
    assert isinstance(chain, RangeErrorModel)
    true = np.full((100, 3, 8), 7.0)
    a = chain.apply(true, np.random.default_rng(1))
    b = chain.apply(true, np.random.default_rng(1))
    np.testing.assert_array_equal(a, b)
    assert a.shape == true.shape
    finite = a[np.isfinite(a)]
    np.testing.assert_allclose(finite * 100, np.round(finite * 100), atol=1e-9)


def test_nan_input_stays_nan() -> None:
    out = Chain((GaussianNoise(0.1), DistanceNoise(0.0, 0.01), Quantise())).apply([np.nan, 3.0], rng())
    assert np.isnan(out[0]) and np.isfinite(out[1])


@pytest.mark.parametrize(
    ("factory", "match"),
    [
        (lambda: GaussianNoise(-1.0), "non-negative"),
        (lambda: Dropout(1.5), r"\[0, 1\]"),
        (lambda: StaleRepeat(-0.1), r"\[0, 1\]"),
        (lambda: Nlos(0.1, 0.0, 1.0), "shape"),
        (lambda: MaxRange(0.0), "positive"),
        (lambda: Quantise(0.0), "positive"),
        (lambda: DistanceNoise(0.1, float("nan")), "finite"),
    ],
)
def test_bad_parameters(factory: object, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        factory()  # type: ignore[operator]


def test_negative_true_range_rejected() -> None:
    with pytest.raises(ConfigError, match="non-negative"):
        GaussianNoise(0.1).apply([-1.0], rng())


def test_zhang_params_cover_all_environments_and_channels() -> None:
    for env in ZhangEnvironment:
        for ch in ZHANG_CHANNELS:
            p = ZHANG_LINK_PARAMS[(env.value, ch)]
            assert p.los_sigma0_m > 0 and p.nlos_mean_excess_m > 0
    assert ZhangEnvironment.parse(0) is ZhangEnvironment.OUTDOOR
    assert ZhangEnvironment.parse("Environment1") is ZhangEnvironment.INDOOR
    with pytest.raises(ConfigError, match="outdoor"):
        ZhangEnvironment.parse("moon")
    with pytest.raises(ConfigError, match="channel 9"):
        zhang_error_model("outdoor", 9)


def test_zhang_los_model_reproduces_fitted_median() -> None:
    p = ZHANG_LINK_PARAMS[("outdoor", 2)]
    model = zhang_error_model("outdoor", 2, nlos_probability=0.0, stale_probability=0.0, link_bias=False)
    e = model.apply(np.full(N, 12.0), rng(), channel=2) - 12.0
    assert np.median(e) == pytest.approx(p.los_bias0_m + 12.0 * p.los_bias_slope, abs=0.011)


@settings(deadline=None, max_examples=60)
@given(
    sigma=st.floats(0.0, 2.0),
    p_drop=st.floats(0.0, 1.0),
    p_nlos=st.floats(0.0, 1.0),
    shape=st.tuples(st.integers(1, 6), st.integers(1, 5)),
    seed=st.integers(0, 2**31),
)
def test_chain_properties(
    sigma: float, p_drop: float, p_nlos: float, shape: tuple[int, int], seed: int
) -> None:
    chain = Chain(
        (GaussianNoise(sigma), Nlos(p_nlos, 1.5, 0.2), Dropout(p_drop), StaleRepeat(0.3), Quantise())
    )
    true = np.random.default_rng(seed).uniform(0.0, 50.0, shape)
    a = chain.apply(true, np.random.default_rng(seed))
    b = chain.apply(true, np.random.default_rng(seed))
    assert a.shape == true.shape
    np.testing.assert_array_equal(a, b)  # seeded
    finite = a[np.isfinite(a)]
    assert np.all(finite >= 0)
    np.testing.assert_allclose(finite * 100, np.round(finite * 100), atol=1e-6)  # whole centimetres


def test_twr_clock_error_stage() -> None:
    true = np.full((2000, 2), 30.0)
    ds = TwrClockError("ds-asymmetric").apply(true, rng()) - 30.0
    ss = TwrClockError("ss", reply1_s=1e-3).apply(true, rng()) - 30.0
    assert np.sqrt(np.mean(ds**2)) < 0.005  # tick noise only
    assert np.sqrt(np.mean(ss**2)) > 0.1
    with pytest.raises(ConfigError, match="ds-asymmetric"):
        TwrClockError("tdoa")
