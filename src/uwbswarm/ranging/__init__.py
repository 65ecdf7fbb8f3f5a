"""Ranging: TWR timestamp physics, composable range error models, error statistics and fitted parameters.

- :mod:`~uwbswarm.ranging.twr`: SS-TWR, symmetric and asymmetric DS-TWR on 40-bit DW1000 tick counters.
- :mod:`~uwbswarm.ranging.models`: seeded error stages (noise, biases, NLOS, dropouts, stale, quantisation).
- :mod:`~uwbswarm.ranging.stats`: count / mean / std / median / MAD / p95 / share > 1 m per group.
- :mod:`~uwbswarm.ranging.preprocess`: abnormal ranges along a trajectory (jumps, stale repeats) and
  per-channel bias compensation from static-test statistics.
- :mod:`~uwbswarm.ranging.fit` and :mod:`~uwbswarm.ranging.zhang`: the Zhang environments' error models.
"""

from __future__ import annotations

from uwbswarm.ranging.fit import fit_link_error_params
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
from uwbswarm.ranging.preprocess import (
    AbnormalAction,
    PreprocessResult,
    channel_biases,
    detect_jumps,
    detect_stale,
    preprocess_channels,
    preprocess_trajectory,
)
from uwbswarm.ranging.stats import ErrorStats, error_stats, error_stats_table
from uwbswarm.ranging.twr import (
    SPEED_OF_LIGHT,
    TICK_S,
    TwrResult,
    TwrScheme,
    TwrTimestamps,
    estimate_tof,
    simulate_timestamps,
    simulate_twr,
)
from uwbswarm.ranging.zhang import (
    ZHANG_CHANNELS,
    ZHANG_LINK_PARAMS,
    LinkErrorParams,
    ZhangEnvironment,
    zhang_error_model,
    zhang_link_params,
)

__all__ = [
    "SPEED_OF_LIGHT",
    "TICK_S",
    "ZHANG_CHANNELS",
    "ZHANG_LINK_PARAMS",
    "AbnormalAction",
    "Chain",
    "ChannelBias",
    "DistanceBias",
    "DistanceNoise",
    "Dropout",
    "ErrorStats",
    "GaussianNoise",
    "LinkBias",
    "LinkErrorParams",
    "MaxRange",
    "Nlos",
    "PreprocessResult",
    "Quantise",
    "RangeErrorModel",
    "StaleRepeat",
    "TwrClockError",
    "TwrResult",
    "TwrScheme",
    "TwrTimestamps",
    "ZhangEnvironment",
    "channel_biases",
    "detect_jumps",
    "detect_stale",
    "error_stats",
    "error_stats_table",
    "estimate_tof",
    "fit_link_error_params",
    "preprocess_channels",
    "preprocess_trajectory",
    "simulate_timestamps",
    "simulate_twr",
    "zhang_error_model",
    "zhang_link_params",
]
