"""Ranging-error statistics and the error-model fit (synthetic data with known parameters, then real)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uwbswarm.errors import ConfigError
from uwbswarm.ranging.fit import fit_link_error_params
from uwbswarm.ranging.stats import error_stats, error_stats_table

FIT_ATOL_M = 0.01


def test_error_stats_known_values() -> None:
    s = error_stats([0.0, 1.0, -2.0, 3.0, np.nan])
    assert s.count == 4 and s.missing == 1
    assert s.mean_m == pytest.approx(0.5)
    assert s.median_m == pytest.approx(0.5)
    assert s.share_over_1m == pytest.approx(0.5)
    assert s.rmse_m == pytest.approx(np.sqrt(14 / 4))
    empty = error_stats([np.nan])
    assert empty.count == 0 and np.isnan(empty.mean_m)


def test_mad_estimates_sigma_despite_outliers() -> None:
    rng = np.random.default_rng(3)
    e = np.concatenate([rng.normal(0, 0.1, 10000), np.full(500, 50.0)])
    s = error_stats(e)
    assert s.mad_m == pytest.approx(0.1, rel=0.1)
    assert s.std_m > 1.0


def test_error_stats_table_groups() -> None:
    frame = pd.DataFrame({"g": ["a", "a", "b"], "h": [1, 1, 2], "error_m": [0.1, 0.3, 2.0]})
    table = error_stats_table(frame, ["g", "h"])
    assert list(table["g"]) == ["a", "b"]
    assert table.loc[0, "mean_m"] == pytest.approx(0.2)
    assert table.loc[1, "share_over_1m"] == 1.0
    assert len(error_stats_table(frame, [])) == 1
    with pytest.raises(ConfigError, match="missing column"):
        error_stats_table(frame, ["nope"])


def _synthetic_samples(rng: np.random.Generator) -> pd.DataFrame:
    rows = []
    for d in (3.0, 6.0, 9.0, 12.0, 15.0):
        n = 4000
        los = d + 0.05 + 0.01 * d + rng.normal(0, 0.02 + 0.002 * d, n)
        nlos = d + 0.05 + 0.01 * d + 0.2 + rng.gamma(2.0, 0.3, n)
        rows.append(pd.DataFrame({"condition": "los", "true_m": d, "range_m": los}))
        rows.append(pd.DataFrame({"condition": "nlos", "true_m": d, "range_m": nlos}))
    return pd.concat(rows).assign(environment="outdoor", channel=3)


def test_fit_recovers_known_parameters() -> None:
    p = fit_link_error_params(_synthetic_samples(np.random.default_rng(5)))[("outdoor", 3)]
    assert p.los_bias0_m == pytest.approx(0.05, abs=FIT_ATOL_M)
    assert p.los_bias_slope == pytest.approx(0.01, abs=0.002)
    assert p.los_sigma0_m == pytest.approx(0.02, abs=FIT_ATOL_M)
    assert p.los_sigma_slope == pytest.approx(0.002, abs=0.001)
    assert p.nlos_mean_excess_m == pytest.approx(0.2 + 0.6, abs=0.03)


def test_fit_rejects_bad_samples() -> None:
    s = _synthetic_samples(np.random.default_rng(5))
    with pytest.raises(ConfigError, match="lack column"):
        fit_link_error_params(s.drop(columns="channel"))
    with pytest.raises(ConfigError, match="unknown condition"):
        fit_link_error_params(s.assign(condition="foggy"))
    with pytest.raises(ConfigError, match="no LOS"):
        fit_link_error_params(s[s["condition"] == "nlos"])


def test_shipped_constants_match_fit_on_shared_data(zhang_root: Path) -> None:
    from uwbswarm.io import read_dataset, static_error_table
    from uwbswarm.ranging.zhang import ZHANG_LINK_PARAMS

    table = static_error_table([c for c in read_dataset(zhang_root).static if c.channel == 2])
    samples = pd.DataFrame(
        {
            "environment": table["environment"].str.lower(),
            "condition": np.where(table["los"], "los", "nlos"),
            "channel": table["channel"],
            "true_m": table["true_m"],
            "range_m": table["range_m"],
        }
    )
    fitted = fit_link_error_params(samples)
    assert set(fitted) == {("indoor", 2), ("outdoor", 2)}
    for key, p in fitted.items():
        ref = ZHANG_LINK_PARAMS[key]
        assert p.los_bias0_m == pytest.approx(ref.los_bias0_m, abs=1e-4)
        assert p.los_sigma0_m == pytest.approx(ref.los_sigma0_m, abs=1e-4)
        assert p.nlos_scale_m == pytest.approx(ref.nlos_scale_m, abs=1e-4)
