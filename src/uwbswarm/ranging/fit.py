"""Fit range error model parameters from static ranging tests (the Zhang technical-validation captures).

Input: one row per decoded range of a static test, with columns

==============  ===========================================================
``environment``  ``"outdoor"`` or ``"indoor"``
``condition``    ``"los"`` or ``"nlos"``
``channel``      LinkTrack channel (int)
``true_m``       the laser-measured distance (m)
``range_m``      the UWB range (m)
==============  ===========================================================

Procedure, per (environment, channel):

1. Per distance d, robust location and scale of the LOS errors ``e = range - true``: the median ``mu(d)``
   and the normal-scaled MAD ``s(d)`` (outliers from multipath bursts do not move them).
2. LOS bias trend ``mu(d) ~ b0 + b1 d``: Theil-Sen line through the 7 medians (scipy.stats.theilslopes),
   robust to one bad set-up.
3. LOS noise ``s(d) ~ s0 + s1 d``: ordinary least squares through the 7 MADs; a negative slope is set to 0
   (with ``s0`` the mean MAD), since noise that falls with distance would extrapolate to negative sigma.
4. Per-set-up offset: the normal-scaled MAD of the residuals ``mu(d) - (b0 + b1 d)``; these are constant
   within one placement of the nodes and so are modelled as a per-link bias (:class:`~.models.LinkBias`).
5. NLOS excess ``x = e_NLOS - mu_LOS(d)`` (NLOS error minus the LOS median at the same distance and channel),
   pooled over distances. Negative excesses (the obstacle did not delay the first path) are set to 0. The
   offset is the 5th percentile of ``x``; ``x - offset`` is fitted by a Gamma distribution by the method of
   moments (shape = mean^2 / var, scale = var / mean): closed-form and stable, where a maximum-likelihood
   fit is dragged by the many values at the clipping point.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy import stats as sps

from uwbswarm.errors import ConfigError
from uwbswarm.ranging.zhang import LinkErrorParams

__all__ = ["REQUIRED_COLUMNS", "fit_link_error_params"]

REQUIRED_COLUMNS = ("environment", "condition", "channel", "true_m", "range_m")
_NLOS_OFFSET_PERCENTILE = 5.0


def _mad(x: np.ndarray) -> float:
    return float(sps.median_abs_deviation(x, scale="normal"))


def _fit_one(env: str, channel: int, los: pd.DataFrame, nlos: pd.DataFrame) -> LinkErrorParams:
    los_e = los["range_m"] - los["true_m"]
    per_d = los.assign(e=los_e).groupby("true_m")["e"]
    d = np.asarray(per_d.median().index, dtype=np.float64)
    mu = per_d.median().to_numpy(np.float64)
    s = per_d.apply(lambda x: _mad(x.to_numpy())).to_numpy(np.float64)
    if len(d) < 2:
        raise ConfigError(
            f"fit: {env} channel {channel} has LOS data at {len(d)} distance(s); need at least 2"
        )
    b1, b0, _, _ = sps.theilslopes(mu, d)
    s1, s0 = np.polyfit(d, s, 1)
    if s1 < 0:
        s1, s0 = 0.0, float(np.mean(s))
    link_sigma = _mad(mu - (b0 + b1 * d))
    mu_at = dict(zip(d.tolist(), mu.tolist(), strict=True))
    if len(nlos):
        ref = nlos["true_m"].map(mu_at)
        if ref.isna().any():
            bad = sorted(nlos.loc[ref.isna(), "true_m"].unique().tolist())
            raise ConfigError(f"fit: {env} channel {channel} has NLOS distances {bad} without LOS data")
        x = np.maximum((nlos["range_m"] - nlos["true_m"] - ref).to_numpy(np.float64), 0.0)
        offset = float(np.percentile(x, _NLOS_OFFSET_PERCENTILE))
        y = x - offset
        m, v = float(np.mean(y)), float(np.var(y))
        shape, scale = (m * m / v, v / m) if m > 0 and v > 0 else (1.0, 0.0)
        n_nlos = len(nlos)
    else:
        offset, shape, scale, n_nlos = 0.0, 1.0, 0.0, 0
    return LinkErrorParams(
        environment=env,
        channel=int(channel),
        los_bias0_m=float(b0),
        los_bias_slope=float(b1),
        los_sigma0_m=float(s0),
        los_sigma_slope=float(s1),
        link_bias_sigma_m=link_sigma,
        nlos_offset_m=offset,
        nlos_shape=float(shape),
        nlos_scale_m=float(scale),
        n_los=len(los),
        n_nlos=n_nlos,
    )


def fit_link_error_params(samples: pd.DataFrame) -> dict[tuple[str, int], LinkErrorParams]:
    """Fit :class:`~uwbswarm.ranging.zhang.LinkErrorParams` per (environment, channel).

    Parameters
    ----------
    samples : DataFrame
        Columns :data:`REQUIRED_COLUMNS` (module docstring); ranges in metres, NaN rows dropped.

    Returns
    -------
    dict
        ``{(environment, channel): LinkErrorParams}``, sorted by key.
    """
    missing = [c for c in REQUIRED_COLUMNS if c not in samples.columns]
    if missing:
        raise ConfigError(f"fit: samples lack column(s) {missing}; found {list(samples.columns)}")
    data = samples.dropna(subset=["range_m", "true_m"])
    conditions = set(data["condition"].unique()) - {"los", "nlos"}
    if conditions:
        raise ConfigError(f"fit: unknown condition(s) {sorted(conditions)}; expected 'los' or 'nlos'")
    out: dict[tuple[str, int], LinkErrorParams] = {}
    for (env, ch), group in data.groupby(["environment", "channel"], sort=True):
        los = group[group["condition"] == "los"]
        if los.empty:
            raise ConfigError(f"fit: {env} channel {ch} has no LOS samples")
        out[(str(env), int(ch))] = _fit_one(str(env), int(ch), los, group[group["condition"] == "nlos"])
    return out
