"""Ranging error analysis of static tests (Zhang et al. Technical Validation, Figs. 9-10).

The input is the list of decoded static captures (:class:`uwbswarm.io.zhang.dataset.StaticCapture`, real or
synthetic); each frame's block-0 ``dis0`` is one range at a known distance. The raw decoded frames are used
as they are: the authors' plotting scripts append two rounds of synthetic +-5 cm jitter before drawing their
histograms, which is not reproduced here. Statistics come from :mod:`uwbswarm.ranging.stats`.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from uwbswarm.analysis.report import Table
from uwbswarm.errors import DatasetError
from uwbswarm.io import StaticCapture
from uwbswarm.ranging.stats import error_stats_table

__all__ = ["RangingErrorAnalysis", "analyze_static_tests", "static_samples", "stats_table"]

_SITE_ENV = {"Outdoor": "outdoor (Env. 0)", "Indoor": "indoor (Env. 1)"}


def static_samples(captures: Iterable[StaticCapture]) -> pd.DataFrame:
    """One row per decoded range of the static captures.

    Returns
    -------
    DataFrame
        ``environment`` (str), ``condition`` (``LOS``/``NLOS``), ``channel``, ``distance`` (folder 1..7),
        ``capture`` (file 1..10), ``true_m``, ``range_m``, ``error_m`` (range - true, m). Frames whose
        range is missing (0 on the wire) have NaN ``range_m``/``error_m``.
    """
    parts = []
    for cap in captures:
        r = cap.range_m
        parts.append(
            pd.DataFrame(
                {
                    "environment": _SITE_ENV.get(str(cap.site.value), str(cap.site.value)),
                    "condition": str(cap.propagation.value),
                    "channel": np.int64(cap.channel),
                    "distance": np.int64(cap.distance),
                    "capture": np.int64(cap.capture),
                    "true_m": float(cap.true_m),
                    "range_m": r,
                    "error_m": r - cap.true_m,
                }
            )
        )
    if not parts:
        raise DatasetError(
            "no static ranging captures to analyse (Technical_validation/Range_error is empty)"
        )
    return pd.concat(parts, ignore_index=True)


@dataclass(frozen=True, slots=True)
class RangingErrorAnalysis:
    """Static-test ranging errors and their statistics.

    Attributes
    ----------
    samples : DataFrame
        As :func:`static_samples`.
    by_channel : DataFrame
        :func:`uwbswarm.ranging.stats.error_stats_table` per environment, condition and channel.
    by_distance : DataFrame
        The same per environment, condition and true distance (channels pooled).
    by_condition : DataFrame
        Per environment and condition.
    captures : int
        Number of capture files.
    """

    samples: pd.DataFrame
    by_channel: pd.DataFrame
    by_distance: pd.DataFrame
    by_condition: pd.DataFrame
    captures: int


def analyze_static_tests(captures: Iterable[StaticCapture]) -> RangingErrorAnalysis:
    """Decode-to-statistics of every static capture (see the module docstring)."""
    caps = list(captures)
    s = static_samples(caps)
    return RangingErrorAnalysis(
        samples=s,
        by_channel=error_stats_table(s, ["environment", "condition", "channel"]),
        by_distance=error_stats_table(s, ["environment", "condition", "true_m"]),
        by_condition=error_stats_table(s, ["environment", "condition"]),
        captures=len(caps),
    )


def stats_table(frame: pd.DataFrame, keys: list[str], title: str) -> Table:
    """A report table of an :func:`error_stats_table` result (count, mean, std, median, MAD, p95, > 1 m)."""
    cols = [*keys, "count", "mean (m)", "std (m)", "median (m)", "MAD (m)", "p95 |e| (m)", "> 1 m (%)"]
    rows = []
    for r in frame.itertuples(index=False):
        d = r._asdict()
        rows.append(
            (
                *(d[k] for k in keys),
                int(d["count"]),
                d["mean_m"],
                d["std_m"],
                d["median_m"],
                d["mad_m"],
                d["p95_m"],
                100.0 * d["share_over_1m"],
            )
        )
    return Table(columns=tuple(cols), rows=tuple(rows), title=title)
