"""Range preprocessing along a trajectory: abnormal-range screening and per-channel bias compensation.

Zhang et al. (2025) describe a preprocessing step that "identifies abnormal distance data in continuous motion
trajectories" and compensates the ranges with the statistics of the static ranging tests. This module does
both, and says exactly what it changed:

1. **Stale repeats.** A range equal to the previous point's value on the same link (to the wire's 1 cm) is a
   repeat of an old measurement, not a new one: the UAVs move about 0.5 m between trajectory points, so a
   new range to any anchor almost never lands on the same centimetre. About a fifth of the dataset's ranges
   are such repeats.
2. **Jumps.** Along a continuous trajectory a link's range changes smoothly. A range farther than
   ``jump_threshold_m`` from the median of its ``window`` neighbours on each side (stale values left out) is
   abnormal. The default 1.0 m is the largest change the neighbours' median can show for 0.5 m steps over
   +-2 points, and it is the dataset's gross-error mark (share of errors > 1 m).
3. **Bias.** Each channel's bias is the median LOS error of its static tests (:func:`channel_biases`); it
   is subtracted from every range of that channel.

Abnormal ranges are dropped (NaN: the solvers then use the other anchors) or, with ``action="interpolate"``,
replaced by linear interpolation along the trajectory between the nearest good ranges of the same link.
"""

from __future__ import annotations

import enum
import warnings
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pandas as pd

from uwbswarm.arrays import BoolArray, FloatArray
from uwbswarm.errors import ConfigError, GeometryError

__all__ = [
    "DEFAULT_JUMP_THRESHOLD_M",
    "DEFAULT_JUMP_WINDOW",
    "AbnormalAction",
    "PreprocessResult",
    "channel_biases",
    "detect_jumps",
    "detect_stale",
    "preprocess_channels",
    "preprocess_trajectory",
]

#: Largest distance of a range from its neighbours' median before it counts as a jump (m).
DEFAULT_JUMP_THRESHOLD_M = 1.0
#: Neighbours on each side used for the local median.
DEFAULT_JUMP_WINDOW = 2
# Two ranges closer than this are the same wire value (ANCHOR_FRAME0 resolution is 1 cm).
_SAME_VALUE_M = 0.005


class AbnormalAction(enum.StrEnum):
    """What to do with an abnormal range: ``drop`` (NaN) or ``interpolate`` along the trajectory."""

    DROP = "drop"
    INTERPOLATE = "interpolate"

    @classmethod
    def parse(cls, value: str | AbnormalAction) -> AbnormalAction:
        """Accept a member or its value; list the valid values on failure."""
        try:
            return cls(str(value).lower())
        except ValueError:
            raise ConfigError(
                f"abnormal-range action {value!r}; expected one of {[a.value for a in cls]}"
            ) from None


def _as_track(ranges: npt.ArrayLike) -> FloatArray:
    r = np.asarray(ranges, dtype=np.float64)
    if r.ndim < 1 or r.shape[0] < 1:
        raise GeometryError(f"ranges have shape {r.shape}; expected (P, ...) with P trajectory points first")
    return np.where(r > 0, r, np.nan)


def detect_stale(ranges: npt.ArrayLike) -> BoolArray:
    """Ranges that repeat the previous point's value on the same link.

    Parameters
    ----------
    ranges : (P, ...) float, m
        Trajectory points first (e.g. (P, K, M)); NaN, 0 and negative are missing.

    Returns
    -------
    (P, ...) bool
        True at point i > 0 where range i equals range i - 1 (both finite, within 5 mm).
    """
    r = _as_track(ranges)
    out = np.zeros(r.shape, dtype=bool)
    out[1:] = np.abs(r[1:] - r[:-1]) < _SAME_VALUE_M
    return out


def detect_jumps(
    ranges: npt.ArrayLike,
    threshold_m: float = DEFAULT_JUMP_THRESHOLD_M,
    window: int = DEFAULT_JUMP_WINDOW,
    exclude: npt.ArrayLike | None = None,
) -> BoolArray:
    """Ranges far from the median of their neighbours along the trajectory.

    Parameters
    ----------
    ranges : (P, ...) float, m
    threshold_m : float, m
    window : int
        Neighbours on each side (the point itself is not one of them).
    exclude : (P, ...) bool, optional
        Ranges not to use as neighbours (e.g. the stale ones); they are still tested.

    Returns
    -------
    (P, ...) bool
        True where ``|r_i - median(neighbours)| > threshold_m``; False where fewer than 2 neighbours exist.
    """
    if not threshold_m > 0 or window < 1:
        raise ConfigError(f"jump threshold {threshold_m} m and window {window}; expected > 0 and >= 1")
    r = _as_track(ranges)
    ref = r.copy()
    if exclude is not None:
        ref[np.asarray(exclude, dtype=bool)] = np.nan
    p = r.shape[0]
    # Stack the 2 * window neighbours of every point on a new last axis (NaN beyond the ends), then take a
    # NaN-aware median: one vectorised pass instead of a loop over points.
    pad = np.full((window, *r.shape[1:]), np.nan)
    padded = np.concatenate([pad, ref, pad], axis=0)
    offsets = [o for o in range(-window, window + 1) if o != 0]
    neigh = np.stack([padded[window + o : window + o + p] for o in offsets], axis=-1)
    enough = np.isfinite(neigh).sum(axis=-1) >= 2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices give NaN, handled by `enough`
        med = np.nanmedian(neigh, axis=-1)
    return np.asarray(enough & np.isfinite(r) & (np.abs(r - med) > threshold_m), dtype=bool)


def channel_biases(samples: pd.DataFrame, condition: str = "LOS") -> dict[int, float]:
    """Per-channel bias (m): the median static-test error of ``condition`` per channel.

    Parameters
    ----------
    samples : DataFrame
        Columns ``channel``, ``condition`` and ``error_m`` (measured - true, m), e.g. the static samples
        of one environment.
    """
    missing = [c for c in ("channel", "condition", "error_m") if c not in samples.columns]
    if missing:
        raise ConfigError(f"channel_biases: missing column(s) {missing}; found {list(samples.columns)}")
    sub = samples[samples["condition"].astype(str).str.upper() == condition.upper()]
    if sub.empty:
        raise ConfigError(
            f"channel_biases: no {condition} samples; conditions {sorted(samples['condition'].unique())}"
        )
    med = sub.groupby("channel")["error_m"].median()
    return {int(c): float(v) for c, v in med.items()}


@dataclass(frozen=True, slots=True)
class PreprocessResult:
    """What :func:`preprocess_trajectory` produced and changed.

    Attributes
    ----------
    ranges : (P, ...) float64, m
        Preprocessed ranges (NaN for dropped ones).
    stale, jump : (P, ...) bool
        The ranges flagged as stale repeats and as jumps (a range can be both).
    bias_m : float, m
        The bias subtracted.
    action : AbnormalAction
    n_ranges : int
        Finite input ranges.
    n_stale, n_jump, n_abnormal : int
        Flagged ranges (``n_abnormal`` counts the union).
    n_replaced : int
        Abnormal ranges replaced by interpolation (0 with ``drop``).
    """

    ranges: FloatArray
    stale: BoolArray
    jump: BoolArray
    bias_m: float
    action: AbnormalAction
    n_ranges: int
    n_stale: int
    n_jump: int
    n_abnormal: int
    n_replaced: int


def _interpolate(r: FloatArray, bad: BoolArray) -> FloatArray:
    """Linear interpolation along axis 0 over the bad entries, per link; NaN where no good range brackets."""
    flat = r.reshape(r.shape[0], -1).copy()
    badf = bad.reshape(r.shape[0], -1)
    idx = np.arange(flat.shape[0], dtype=np.float64)
    for j in range(flat.shape[1]):
        good = np.isfinite(flat[:, j]) & ~badf[:, j]
        if good.sum() >= 2:
            fill = np.interp(idx, idx[good], flat[good, j], left=np.nan, right=np.nan)
            flat[badf[:, j], j] = fill[badf[:, j]]
        else:
            flat[badf[:, j], j] = np.nan
    return flat.reshape(r.shape)


def preprocess_trajectory(
    ranges: npt.ArrayLike,
    bias_m: float = 0.0,
    *,
    stale: bool = True,
    jump_threshold_m: float | None = DEFAULT_JUMP_THRESHOLD_M,
    window: int = DEFAULT_JUMP_WINDOW,
    action: AbnormalAction | str = AbnormalAction.DROP,
) -> PreprocessResult:
    """Screen abnormal ranges along a trajectory and subtract a bias (see the module docstring).

    Parameters
    ----------
    ranges : (P, ...) float, m
        One channel's ranges with the trajectory points first, e.g. (P, K, M).
    bias_m : float, m
        Subtracted from every range (e.g. ``channel_biases(...)[channel]``).
    stale : bool
        Flag stale repeats.
    jump_threshold_m : float or None, m
        Flag jumps (None: do not).
    window : int
    action : {"drop", "interpolate"}
    """
    act = AbnormalAction.parse(action)
    r = _as_track(ranges)
    st = detect_stale(r) if stale else np.zeros(r.shape, dtype=bool)
    jp = (
        detect_jumps(r, jump_threshold_m, window, exclude=st)
        if jump_threshold_m is not None
        else np.zeros(r.shape, dtype=bool)
    )
    bad = st | jp
    out = r - float(bias_m)
    if act is AbnormalAction.DROP:
        out = np.where(bad, np.nan, out)
        replaced = 0
    else:
        out = _interpolate(out, bad)
        replaced = int(np.sum(bad & np.isfinite(out)))
    return PreprocessResult(
        ranges=out,
        stale=st,
        jump=jp,
        bias_m=float(bias_m),
        action=act,
        n_ranges=int(np.isfinite(r).sum()),
        n_stale=int(st.sum()),
        n_jump=int(jp.sum()),
        n_abnormal=int(bad.sum()),
        n_replaced=replaced,
    )


def preprocess_channels(
    ranges: npt.ArrayLike,
    channels: tuple[int, ...],
    biases: Mapping[int, float] | None = None,
    **kwargs: object,
) -> list[PreprocessResult]:
    """:func:`preprocess_trajectory` per channel of ranges (P, C, ...) with channel c's bias."""
    r = np.asarray(ranges, dtype=np.float64)
    if r.ndim < 2 or r.shape[1] != len(channels):
        raise GeometryError(f"ranges have shape {r.shape}; expected (P, {len(channels)}, ...)")
    b = biases or {}
    return [
        preprocess_trajectory(r[:, j], b.get(c, 0.0), **kwargs)  # type: ignore[arg-type]
        for j, c in enumerate(channels)
    ]
