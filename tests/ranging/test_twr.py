"""TWR timestamp physics: wrap-around, the three estimators, and the seed-000 claim at 30 m."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uwbswarm.errors import ConfigError
from uwbswarm.ranging.twr import (
    COUNTER_MODULUS,
    SPEED_OF_LIGHT,
    TICK_S,
    TwrScheme,
    counter_ticks,
    estimate_tof,
    simulate_timestamps,
    simulate_twr,
    tick_difference,
)

ASYM_MAX_ERROR_M = 1e-3  # the target at 30 m with +-20 ppm crystals
SS_MIN_RMS_M = 0.1  # SS-TWR must be off by at least decimetres
N = 5000


def test_tick_is_dw1000_resolution() -> None:
    assert TICK_S == pytest.approx(15.65e-12, rel=1e-3)
    assert COUNTER_MODULUS == 2.0**40


def test_counter_wraps_and_difference_unwraps() -> None:
    period = COUNTER_MODULUS * TICK_S
    before = counter_ticks(period - 10 * TICK_S)
    after = counter_ticks(period + 5 * TICK_S)
    assert after[()] < before[()]
    assert tick_difference(after, before)[()] == pytest.approx(15.0, abs=1.0)


@pytest.mark.parametrize("scheme", list(TwrScheme))
def test_perfect_clocks_give_exact_range(scheme: TwrScheme) -> None:
    d = np.array([0.0, 1.0, 30.0, 300.0])
    ts = simulate_timestamps(d, 1e-3, 2e-3, 0.0, 0.0, quantise=False)
    got = estimate_tof(ts, scheme) * SPEED_OF_LIGHT
    np.testing.assert_allclose(got, d, atol=1e-6)


def test_asymmetric_ds_twr_below_1mm_at_30m_ss_off_by_decimetres() -> None:
    rng = np.random.default_rng(7)
    d = np.full(N, 30.0)
    reply1 = rng.uniform(0.3e-3, 5e-3, N)
    reply2 = rng.uniform(0.3e-3, 5e-3, N)
    asym = simulate_twr(d, "ds-asymmetric", rng, reply1, reply2, drift_ppm=20.0, quantise=False)
    ss = simulate_twr(d, "ss", rng, reply1, reply2, drift_ppm=20.0, quantise=False)
    sym = simulate_twr(d, TwrScheme.DS_SYMMETRIC, rng, reply1, reply2, drift_ppm=20.0, quantise=False)
    assert np.abs(asym.error_m).max() < ASYM_MAX_ERROR_M
    assert np.sqrt(np.mean(ss.error_m**2)) > SS_MIN_RMS_M
    # Symmetric DS-TWR with unequal replies is biased far beyond the asymmetric form.
    assert np.sqrt(np.mean(sym.error_m**2)) > 100 * np.sqrt(np.mean(asym.error_m**2))


def test_quantised_asymmetric_error_is_zero_mean_and_small() -> None:
    rng = np.random.default_rng(8)
    res = simulate_twr(np.full(N, 30.0), "ds-asymmetric", rng, 1e-3, 0.3e-3)
    assert abs(res.error_m.mean()) < ASYM_MAX_ERROR_M
    assert np.sqrt(np.mean(res.error_m**2)) < ASYM_MAX_ERROR_M
    # Quantisation is visible: readings are whole ticks.
    ts = simulate_timestamps(np.array([5.0]), 1e-3, 1e-3, 3.0, -4.0)
    assert float(ts.ta2[0]).is_integer()


def test_ss_error_matches_first_order_formula() -> None:
    # SS-TWR error ~ (e_A - e_B) * reply / 2 * c for a fixed clock pair.
    ts = simulate_timestamps(10.0, 1e-3, 1e-3, 10.0, -10.0, quantise=False)
    err = estimate_tof(ts, "ss")[0] * SPEED_OF_LIGHT - 10.0
    expected = 20e-6 * 1e-3 / 2 * SPEED_OF_LIGHT
    assert err == pytest.approx(expected, rel=1e-3)


@settings(deadline=None, max_examples=100)
@given(
    d=st.floats(0.0, 500.0),
    ea=st.floats(-40.0, 40.0),
    eb=st.floats(-40.0, 40.0),
    oa=st.floats(0.0, 1e3),
    ob=st.floats(0.0, 1e3),
)
def test_asymmetric_error_bounded_by_drift_times_tof(
    d: float, ea: float, eb: float, oa: float, ob: float
) -> None:
    ts = simulate_timestamps(d, 2e-3, 0.5e-3, ea, eb, oa, ob, quantise=False)
    err = estimate_tof(ts, "ds-asymmetric")[0] * SPEED_OF_LIGHT - d
    # |err| <= d * max|e| * 1e-6 plus float rounding (offsets never matter).
    assert abs(err) <= d * 41e-6 + 1e-6


def test_seeded_runs_repeat() -> None:
    a = simulate_twr(np.full(10, 3.0), "ss", np.random.default_rng(1))
    b = simulate_twr(np.full(10, 3.0), "ss", np.random.default_rng(1))
    np.testing.assert_array_equal(a.range_m, b.range_m)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"distance_m": -1.0}, "non-negative"),
        ({"reply1_s": 0.0}, "reply times must be positive"),
        ({"jitter_s": -1.0}, "jitter"),
        ({"jitter_s": 1e-10}, "Generator"),
    ],
)
def test_bad_inputs(kwargs: dict[str, float], match: str) -> None:
    args: dict[str, float] = {
        "distance_m": 1.0,
        "reply1_s": 1e-3,
        "reply2_s": 1e-3,
        "drift_a_ppm": 0.0,
        "drift_b_ppm": 0.0,
    }
    args.update(kwargs)
    with pytest.raises(ConfigError, match=match):
        simulate_timestamps(**args)  # type: ignore[arg-type]


def test_unknown_scheme_lists_valid() -> None:
    ts = simulate_timestamps(1.0, 1e-3, 1e-3, 0.0, 0.0)
    with pytest.raises(ConfigError, match="ds-asymmetric"):
        estimate_tof(ts, "tdoa")
