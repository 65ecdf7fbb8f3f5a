"""Delays from a static test at known distances: the Zhang static captures, or a user's calibration run.

A static test puts radios at measured distances and records their ranges, so every residual
``range - true distance`` is the sum of the two radios' delays plus noise. With node ids (``tag_id``,
``anchor_id``) the residuals give one delay per node and channel (:func:`uwbswarm.ranging.fit_node_delays`:
robust least squares with the 0.3 m zero-mean prior that splits what the links cannot, e.g. a single
pair's sum, equally); without ids (the Zhang captures name only the channel and the distance), one offset
common to every range of the channel, the mean of the residuals within 3.5 robust sigmas of their densest
mode (:mod:`uwbswarm.calibration.links`). Rows marked NLOS (``los`` false) are left out: a blocked path
is not a delay.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from uwbswarm.arrays import FloatArray
from uwbswarm.calibration.links import MAX_RANGE_M, link_means
from uwbswarm.errors import DatasetError

if TYPE_CHECKING:
    import pandas as pd

    from uwbswarm.io.biases import RangeBiases

__all__ = ["StaticCalibration", "calibrate_static"]

#: Range errors are shifted by this much to pass through the link means as positive ranges, m: a fifth
#: of the longest range the link means take (MAX_RANGE_M), far above any range error of a static test.
SHIFT_M = 0.2 * MAX_RANGE_M

#: Column names accepted for the known distance, m.
TRUE_COLUMNS = ("true_m", "distance_m")


@dataclass(frozen=True, slots=True)
class StaticCalibration:
    """What :func:`calibrate_static` returns.

    Attributes
    ----------
    biases : RangeBiases
        Node rows (with ids) or one common row per channel (without).
    n_ranges : int
        Ranges used.
    rms_m : float
        RMS of the residuals after the offsets, over the ranges within 3.5 robust sigmas.
    notes : list of str
    """

    biases: RangeBiases
    n_ranges: int
    rms_m: float
    notes: list[str] = field(default_factory=list)


def _between_distances(e: FloatArray, true_m: FloatArray) -> float:
    """The deviation of one offset fitted to a test at several distances, m: the spread of the per-distance
    medians over the root of their count. The ranges of one distance share its multipath and geometry, so
    their errors are not independent: the Zhang captures hold hundreds of ranges at each of 7 distances,
    whose medians differ by 0.01-0.47 m, while the independent-error deviation read 0.001 m. 0 with one
    distance (nothing to compare)."""
    distances = np.unique(true_m)
    if len(distances) < 2:
        return 0.0
    medians = np.array([np.median(e[true_m == d]) for d in distances])
    return float(np.std(medians, ddof=1) / np.sqrt(len(distances)))


def calibrate_static(frame: pd.DataFrame, *, source: str = "static test") -> StaticCalibration:
    """Offsets from ranges at known distances (see the module docstring).

    Parameters
    ----------
    frame : DataFrame
        ``range_m`` and ``true_m`` (or ``distance_m``), m; optional ``tag_id`` and ``anchor_id``,
        ``channel``, ``los`` (bool).
    source : str
        Name of the table in messages.

    Returns
    -------
    StaticCalibration
    """
    from uwbswarm.io.biases import RangeBiases
    from uwbswarm.ranging.delays import fit_node_delays

    truth = next((c for c in TRUE_COLUMNS if c in frame.columns), None)
    if truth is None or "range_m" not in frame.columns:
        raise DatasetError(
            f"{source}: needs columns range_m and true_m (or distance_m); found {list(frame.columns)}"
        )
    from uwbswarm.io.tables import coerce_column

    notes: list[str] = []
    f = frame.copy()
    for column, dtype in (("range_m", "float64"), (truth, "float64"), ("channel", "int64")):
        if column in f.columns:
            coerce_column(f, column, dtype, source)
    for column in ("tag_id", "anchor_id"):
        if column in f.columns:
            coerce_column(f, column, "int64", source)
    if "environment" in f.columns and f["environment"].nunique() > 1:
        places = ", ".join(map(str, f["environment"].unique()))
        notes.append(
            f"ranges of several environments pooled ({places}): one offset for all; give one environment's "
            "rows to calibrate it alone"
        )
    if "los" in f.columns:
        los = f["los"].astype(str).str.lower().isin(("true", "1", "yes"))
        if (~los).any():
            notes.append(f"{int((~los).sum())} NLOS ranges left out")
        f = f[los.to_numpy()]
    e_all = f["range_m"].to_numpy(np.float64) - f[truth].to_numpy(np.float64)
    ok = np.isfinite(e_all) & (f["range_m"].to_numpy(np.float64) > 0)
    if (~ok).any():
        notes.append(f"{int((~ok).sum())} ranges left out (not finite, or <= 0)")
    f = f[ok]
    if len(f) == 0:
        raise DatasetError(f"{source}: no valid range at a known distance")
    with_ids = "tag_id" in f.columns and "anchor_id" in f.columns
    channels = np.unique(f["channel"].to_numpy(np.int64)) if "channel" in f.columns else np.array([-1])
    rows: list[tuple[float, float, float, float, float]] = []
    left: list[float] = []
    for ch in channels.tolist():
        part = f if ch == -1 else f[f["channel"].to_numpy(np.int64) == ch]
        e = part["range_m"].to_numpy(np.float64) - part[truth].to_numpy(np.float64)
        chan = np.nan if ch == -1 else float(ch)
        if with_ids:
            a_ids, a = np.unique(part["anchor_id"].to_numpy(np.int64), return_inverse=True)
            t_ids, t = np.unique(part["tag_id"].to_numpy(np.int64), return_inverse=True)
            one = link_means(np.zeros(len(e), np.int64), np.ones(len(e), np.int64), e + SHIFT_M, 2)
            spread = one.spread[0]
            fit = fit_node_delays(a, len(a_ids) + t, e, len(a_ids) + len(t_ids), sigma=float(spread))
            for i, v in enumerate(a_ids.tolist()):
                rows.append((float(v), np.nan, chan, float(fit.delays[i]), float(fit.sigma[i])))
            for j, v in enumerate(t_ids.tolist()):
                rows.append(
                    (
                        np.nan,
                        float(v),
                        chan,
                        float(fit.delays[len(a_ids) + j]),
                        float(fit.sigma[len(a_ids) + j]),
                    )
                )
            resid = e - fit.delays[a] - fit.delays[len(a_ids) + t]
        else:
            # Shifted by SHIFT_M so that the residuals pass as ranges (positive) through the robust mean.
            lm = link_means(np.zeros(len(e), np.int64), np.ones(len(e), np.int64), e + SHIFT_M, 2)
            offset = float(lm.mean[0]) - SHIFT_M
            sd = max(float(lm.std_error[0]), _between_distances(e, part[truth].to_numpy(np.float64)))
            rows.append((np.nan, np.nan, chan, offset, sd))
            resid = e - offset
            spread = float(lm.spread[0])
        left.extend(resid[np.abs(resid) <= 3.5 * max(float(spread), 1e-3)].tolist())
    if not with_ids:
        notes.append("no tag_id/anchor_id columns: one offset common to every range of each channel")
    arr = np.array(rows, dtype=np.float64)
    biases = RangeBiases(arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3], arr[:, 4])
    rms = float(np.sqrt(np.mean(np.square(left)))) if left else float("nan")
    return StaticCalibration(biases, len(f), rms, notes)
