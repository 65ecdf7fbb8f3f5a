"""uwbswarm.ranging.preprocess (written by the analysis helper; tests kept here with the analysis)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from uwbswarm.errors import ConfigError, GeometryError
from uwbswarm.ranging.preprocess import (
    channel_biases,
    detect_jumps,
    detect_stale,
    preprocess_channels,
    preprocess_trajectory,
)

ATOL_M = 1e-12


def _track() -> np.ndarray:
    # One link, 10 points moving 0.5 m per point: 5.0, 5.5, ... 9.5 m.
    return 5.0 + 0.5 * np.arange(10.0)


def test_stale_repeat_flagged_and_first_point_never() -> None:
    r = _track()
    r[4] = r[3]
    st = detect_stale(r)
    assert st.tolist() == [False] * 4 + [True] + [False] * 5
    assert not detect_stale(np.full(1, 3.0)).any()


def test_jump_flagged_but_smooth_motion_not() -> None:
    r = _track()
    assert not detect_jumps(r).any()
    r[6] += 2.0
    jp = detect_jumps(r)
    assert jp.tolist() == [i == 6 for i in range(10)]


def test_missing_and_zero_ranges_are_not_flagged() -> None:
    r = _track()
    r[2] = 0.0
    r[3] = np.nan
    assert not detect_stale(r).any()
    assert not detect_jumps(r).any()


def test_preprocess_drop_bias_and_counts() -> None:
    r = np.stack([_track(), _track() + 1.0], axis=1)  # (P=10, links=2)
    r[4, 0] = r[3, 0]  # stale
    r[7, 1] += 3.0  # jump
    res = preprocess_trajectory(r, bias_m=0.25)
    assert (res.n_ranges, res.n_stale, res.n_jump, res.n_abnormal, res.n_replaced) == (20, 1, 1, 2, 0)
    assert np.isnan(res.ranges[4, 0]) and np.isnan(res.ranges[7, 1])
    np.testing.assert_allclose(res.ranges[0], [5.0 - 0.25, 6.0 - 0.25], atol=ATOL_M)


def test_preprocess_interpolate_restores_smooth_values() -> None:
    r = _track()
    r[5] += 4.0
    res = preprocess_trajectory(r, action="interpolate")
    assert res.n_replaced == 1
    np.testing.assert_allclose(res.ranges, _track(), atol=1e-9)


def test_channel_biases_median_los() -> None:
    s = pd.DataFrame(
        {
            "channel": [2, 2, 2, 3, 3, 3],
            "condition": ["LOS", "LOS", "NLOS", "LOS", "LOS", "LOS"],
            "error_m": [0.1, 0.3, 5.0, -0.1, -0.2, 0.9],
        }
    )
    b = channel_biases(s)
    assert b[2] == pytest.approx(0.2) and b[3] == pytest.approx(-0.1)


def test_per_channel_wrapper_uses_each_bias() -> None:
    r = np.stack([_track(), _track()], axis=1)[:, :, None]  # (P, C=2, 1)
    out = preprocess_channels(r, (2, 5), {2: 0.1, 5: -0.1})
    assert out[0].ranges[0, 0] == pytest.approx(4.9) and out[1].ranges[0, 0] == pytest.approx(5.1)


def test_bad_inputs() -> None:
    with pytest.raises(ConfigError, match="expected one of"):
        preprocess_trajectory(_track(), action="smooth")
    with pytest.raises(ConfigError, match="expected > 0"):
        detect_jumps(_track(), threshold_m=0.0)
    with pytest.raises(GeometryError, match="expected"):
        detect_stale(np.float64(3.0))
    with pytest.raises(GeometryError, match=r"expected \(P, 3"):
        preprocess_channels(np.zeros((4, 2, 1)), (2, 3, 4))
    with pytest.raises(ConfigError, match="no LOS samples"):
        channel_biases(pd.DataFrame({"channel": [2], "condition": ["NLOS"], "error_m": [1.0]}))
