"""Ranging-error statistics: robust and classical summaries, overall or per group.

The error of a range is ``measured - true`` (m). Missing ranges (NaN) are counted apart and left out of
every statistic. The robust pair (median, MAD) is what the error-model fit uses, since the Zhang static tests
and flights carry outliers that would dominate a mean and a standard deviation.

``mad_m`` is the *scaled* median absolute deviation, ``1.4826 * median(|e - median(e)|)``
(scipy.stats.median_abs_deviation with ``scale="normal"``), so it estimates sigma for Gaussian errors.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields

import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy import stats as sps

from uwbswarm.errors import ConfigError

__all__ = ["ErrorStats", "error_stats", "error_stats_table"]

#: Errors larger than this (in absolute value) count as gross errors in ``share_over_1m``.
GROSS_ERROR_M = 1.0


@dataclass(frozen=True, slots=True)
class ErrorStats:
    """Summary of ranging errors (all in metres except the counts and shares).

    Attributes
    ----------
    count : int
        Finite errors used.
    missing : int
        NaN entries left out.
    mean_m, std_m, median_m, mad_m, p95_m, rmse_m : float, m
        ``p95_m`` is the 95th percentile of ``|e|``; ``std_m`` uses ``ddof=1``; ``mad_m`` is scaled to sigma.
    share_over_1m : float
        Fraction of finite errors with ``|e| > 1 m``.
    """

    count: int
    missing: int
    mean_m: float
    std_m: float
    median_m: float
    mad_m: float
    p95_m: float
    rmse_m: float
    share_over_1m: float


def error_stats(errors: npt.ArrayLike) -> ErrorStats:
    """Summarise an array of range errors (m, any shape; NaN = missing).

    Returns NaN statistics (and ``count == 0``) when no finite error is present.
    """
    e = np.asarray(errors, dtype=np.float64).ravel()
    finite = e[np.isfinite(e)]
    missing = int(e.size - finite.size)
    n = int(finite.size)
    if n == 0:
        nan = float("nan")
        return ErrorStats(0, missing, nan, nan, nan, nan, nan, nan, nan)
    abs_e = np.abs(finite)
    return ErrorStats(
        count=n,
        missing=missing,
        mean_m=float(finite.mean()),
        std_m=float(finite.std(ddof=1)) if n > 1 else float("nan"),
        median_m=float(np.median(finite)),
        mad_m=float(sps.median_abs_deviation(finite, scale="normal")),
        p95_m=float(np.percentile(abs_e, 95)),
        rmse_m=float(np.sqrt(np.mean(finite**2))),
        share_over_1m=float(np.mean(abs_e > GROSS_ERROR_M)),
    )


def error_stats_table(frame: pd.DataFrame, by: Sequence[str], column: str = "error_m") -> pd.DataFrame:
    """Per-group :class:`ErrorStats` as a tidy DataFrame.

    Parameters
    ----------
    frame : DataFrame
        One row per range, with the grouping columns and ``column``.
    by : sequence of str
        Grouping columns (e.g. ``["environment", "condition", "channel", "true_m"]``); empty for one row.
    column : str
        The error column (m).

    Returns
    -------
    DataFrame
        The ``by`` columns followed by the fields of :class:`ErrorStats`, one row per group, sorted.
    """
    missing = [c for c in (*by, column) if c not in frame.columns]
    if missing:
        raise ConfigError(f"error_stats_table: missing column(s) {missing}; found {list(frame.columns)}")
    names = [f.name for f in fields(ErrorStats)]
    if not by:
        return pd.DataFrame([asdict(error_stats(frame[column].to_numpy()))], columns=names)
    rows = []
    for key, group in frame.groupby(list(by), sort=True, dropna=False):
        keys = key if isinstance(key, tuple) else (key,)
        rows.append({**dict(zip(by, keys, strict=True)), **asdict(error_stats(group[column].to_numpy()))})
    return pd.DataFrame(rows, columns=[*by, *names])
