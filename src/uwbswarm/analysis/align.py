"""Bring estimates and truth into correspondence: in time (interpolated truth) and in space (alignment).

Time. Truth from motion capture (30-120 Hz) or RTK (10 Hz) comes at its own times, not at the estimates'.
:func:`interpolate_truth` interpolates it linearly to each estimate time ``tau`` between the two truth
samples that bracket it, ``t_i <= tau <= t_(i+1)``::

    p(tau) = p_i + (tau - t_i) / (t_(i+1) - t_i) * (p_(i+1) - p_i)

and only when *both* ``tau - t_i`` and ``t_(i+1) - tau`` are at most ``max_diff`` (s); otherwise the
estimate lies in a truth gap and is left unmatched rather than scored against a straight line drawn across
the gap. An estimate before the first or after the last truth sample is outside the span; one that falls on
a truth sample takes it as is. The default ``max_diff`` is :data:`DEFAULT_T_MAX_DIFF_INTERVALS` times the
median truth sample interval (:func:`default_max_diff`): one or two dropped truth samples are bridged, a
longer outage is not.

Space. An estimator may work in a frame that differs from the truth's by a rigid motion (anchors surveyed in
another frame, a motion-capture origin). :func:`fit_alignment` finds the motion ``p -> R p + t`` of the
estimates onto the truth that minimises ``sum_i |R p_i + t - q_i|^2``:

- ``translation``: ``R = I``, ``t`` = mean of ``q_i - p_i`` (the mean offset removed);
- ``se3``: Kabsch / Umeyama without scale (Umeyama 1991, Eqs. 34-43 with c = 1): with the centroids
  ``mu_p``, ``mu_q`` and the cross-covariance ``H = sum (p_i - mu_p)(q_i - mu_q)^T = U S V^T``,
  ``R = V diag(1, 1, det(V U^T)) U^T`` and ``t = mu_q - R mu_p``.

Tables. :func:`match_truth` applies the above to a whole estimate table (per tag, and per ``flight`` /
``channel`` when the truth has them) and counts the outcome in an :class:`Overlap`; ``epoch`` keys are
matched exactly instead.

Every position is in metres, times in seconds, angles in radians. pandas is imported only for the type
hints, so that this module (and ``uwbswarm evaluate --help``, which lists :class:`AlignMode`) starts at once.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import BoolArray, FloatArray
from uwbswarm.choice import Choice
from uwbswarm.errors import DatasetError, GeometryError

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "DEFAULT_T_MAX_DIFF_INTERVALS",
    "OWNER_SHARE",
    "WEAK_SPREAD",
    "AlignMode",
    "Alignment",
    "Overlap",
    "TimeMatch",
    "default_max_diff",
    "fit_alignment",
    "interpolate_truth",
    "match_truth",
    "truth_owners",
]

#: Default ``max_diff`` in units of the truth's median sample interval (see the module docstring).
DEFAULT_T_MAX_DIFF_INTERVALS = 2.5

# Below this ratio of the second to the first singular value of the centred estimates they are collinear and
# the rotation about their line is undetermined.
_COLLINEAR_RATIO = 1e-9
#: Below this ratio the estimates lie in a band a tenth as wide as they are long: the rotation about its line
#: is fitted to that small spread and turns to absorb their errors (a straight Zhang flight fitted 130-153
#: degrees about its path and halved its RMSE). Said with the fit, not refused.
WEAK_SPREAD = 0.1


class AlignMode(Choice):
    """How the estimates are moved onto the truth before the metrics."""

    __label__ = "alignment"
    NONE = "none"
    TRANSLATION = "translation"
    SE3 = "se3"


@dataclass(frozen=True, slots=True)
class TimeMatch:
    """Result of :func:`interpolate_truth` for ``N`` query times.

    Attributes
    ----------
    positions : (N, 3) float64, m
        Truth at the query times; NaN where not matched.
    matched, outside, in_gap : (N,) bool
        Interpolated; before the first or after the last truth sample; between two truth samples of which
        at least one is farther than ``max_diff``. Exactly one of the three holds for every query.
    """

    positions: FloatArray
    matched: BoolArray
    outside: BoolArray
    in_gap: BoolArray


def default_max_diff(times: Sequence[npt.ArrayLike]) -> tuple[float, float]:
    """Default ``max_diff`` (s) from sorted truth times, and the median sample interval (s) it derives from.

    Parameters
    ----------
    times : sequence of (n,) float64 arrays, s
        Strictly increasing truth times, one array per trajectory (tag); the intervals of all are pooled.
    """
    parts = [np.diff(np.asarray(t, dtype=np.float64)) for t in times]
    steps = np.concatenate(parts) if parts else np.empty(0)
    steps = steps[np.isfinite(steps) & (steps > 0)]
    if steps.size == 0:
        raise DatasetError("truth: no two distinct sample times, so no sample interval to match within")
    median = float(np.median(steps))
    return DEFAULT_T_MAX_DIFF_INTERVALS * median, median


def interpolate_truth(
    truth_t: npt.ArrayLike, truth_p: npt.ArrayLike, query_t: npt.ArrayLike, max_diff: float
) -> TimeMatch:
    """Linear interpolation of one truth trajectory to the query times, without crossing gaps.

    Parameters
    ----------
    truth_t : (n,) float64, s
        Strictly increasing truth times, n >= 2.
    truth_p : (n, 3) float64, m
        Truth positions (finite).
    query_t : (N,) float64, s
        Estimate times in the truth's time base, any order.
    max_diff : float, s
        Largest distance allowed from a query to each of its two bracketing truth samples.
    """
    tt = np.asarray(truth_t, dtype=np.float64)
    tp = np.asarray(truth_p, dtype=np.float64)
    q = np.asarray(query_t, dtype=np.float64)
    if tt.ndim != 1 or tt.size < 2 or tp.shape != (tt.size, 3):
        raise GeometryError(
            f"truth times have shape {tt.shape} and positions {tp.shape}; expected (n,) and (n, 3), n >= 2"
        )
    if not np.all(np.diff(tt) > 0):
        raise GeometryError("truth times must be strictly increasing")
    if not max_diff > 0:
        raise GeometryError(f"max_diff is {max_diff} s; expected a positive number")
    n = tt.size
    # j: first truth sample at or after the query; the bracket is (j - 1, j).
    j = np.searchsorted(tt, q, side="left")
    jc = np.clip(j, 0, n - 1)
    exact = (j < n) & (tt[jc] == q)
    outside = ~exact & ((j == 0) | (j == n) | ~np.isfinite(q))
    lo = np.clip(j - 1, 0, n - 2)
    hi = lo + 1
    inner = ~exact & ~outside
    near = (q - tt[lo] <= max_diff) & (tt[hi] - q <= max_diff)
    matched = exact | (inner & near)
    in_gap = inner & ~near
    w = np.where(inner, (q - tt[lo]) / (tt[hi] - tt[lo]), 0.0)
    pos = tp[lo] + w[:, None] * (tp[hi] - tp[lo])
    pos[exact] = tp[jc[exact]]
    pos[~matched] = np.nan
    return TimeMatch(positions=pos, matched=matched, outside=outside, in_gap=in_gap)


@dataclass(frozen=True, slots=True)
class Alignment:
    """A rigid motion ``p -> R p + t`` that moves estimates onto the truth.

    Attributes
    ----------
    mode : AlignMode
    rotation : (3, 3) float64
        ``R`` (the identity for ``none`` and ``translation``).
    translation : (3,) float64, m
        ``t``.
    count : int
        Matched estimate/truth pairs the motion was fitted on (0 for ``none``).
    spread : float
        The estimates' second over first singular value (centred), for ``se3``: how far they leave a line.
        Under :data:`WEAK_SPREAD` the rotation about that line is weakly determined (:attr:`weak`).
    """

    mode: AlignMode
    rotation: FloatArray = field(default_factory=lambda: np.eye(3))
    translation: FloatArray = field(default_factory=lambda: np.zeros(3))
    count: int = 0
    spread: float = 1.0

    @property
    def weak(self) -> bool:
        """Whether a rotation was fitted to a nearly straight track (see ``spread``)."""
        return self.mode is AlignMode.SE3 and self.spread < WEAK_SPREAD

    @property
    def angle(self) -> float:
        """Rotation angle (rad), from ``trace R = 1 + 2 cos(angle)``."""
        c = (float(np.trace(self.rotation)) - 1.0) / 2.0
        return float(np.arccos(np.clip(c, -1.0, 1.0)))

    @property
    def axis(self) -> FloatArray:
        """Unit rotation axis ``(3,)`` (from the skew part of ``R``); zeros when there is no rotation."""
        r = self.rotation
        v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
        norm = float(np.linalg.norm(v))
        if norm < 1e-12:
            if self.angle < 1e-9:
                return np.zeros(3)
            # A half turn: R = 2 a a^T - I, so the axis is the largest column of R + I.
            m = r + np.eye(3)
            col = m[:, int(np.argmax(np.linalg.norm(m, axis=0)))]
            return np.asarray(col / np.linalg.norm(col), dtype=np.float64)
        return np.asarray(v / norm, dtype=np.float64)

    def apply(self, points: npt.ArrayLike) -> FloatArray:
        """``R p + t`` for points ``(..., 3)`` (m); NaN rows stay NaN."""
        p = np.asarray(points, dtype=np.float64)
        return np.asarray(p @ self.rotation.T + self.translation, dtype=np.float64)

    def apply_covariance(self, covariance: npt.ArrayLike) -> FloatArray:
        """``R P R^T`` for covariances ``(..., 3, 3)`` (m^2): the error of ``R p + t`` has this covariance."""
        c = np.asarray(covariance, dtype=np.float64)
        return np.asarray(self.rotation @ c @ self.rotation.T, dtype=np.float64)

    def as_dict(self) -> dict[str, object]:
        """Plain dictionary for JSON output."""
        return {
            "mode": self.mode.value,
            "count": self.count,
            "translation_m": [float(v) for v in self.translation],
            "rotation": [[float(v) for v in row] for row in self.rotation],
            "angle_rad": self.angle,
            "axis": [float(v) for v in self.axis],
            "spread": self.spread,
            "weak": self.weak,
        }


def fit_alignment(estimate: npt.ArrayLike, truth: npt.ArrayLike, mode: str | AlignMode) -> Alignment:
    """The rigid motion of ``mode`` that best moves ``estimate`` onto ``truth`` (least squares).

    Parameters
    ----------
    estimate, truth : (n, 3) float64, m
        Matched pairs; rows with a NaN in either are left out of the fit.
    mode : AlignMode or {"none", "translation", "se3"}

    Raises
    ------
    GeometryError
        Too few pairs (1 for ``translation``, 3 for ``se3``) or, for ``se3``, collinear estimates (the
        rotation about their line is then undetermined).
    """
    m = AlignMode.parse(mode)
    p = np.asarray(estimate, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(truth, dtype=np.float64).reshape(-1, 3)
    if p.shape != q.shape:
        raise GeometryError(f"estimate has shape {p.shape} and truth {q.shape}; expected the same (n, 3)")
    if m is AlignMode.NONE:
        return Alignment(mode=m)
    ok = np.isfinite(p).all(axis=1) & np.isfinite(q).all(axis=1)
    p, q = p[ok], q[ok]
    need = 1 if m is AlignMode.TRANSLATION else 3
    if len(p) < need:
        raise GeometryError(f"{m.value} alignment needs at least {need} matched estimate(s); got {len(p)}")
    mu_p, mu_q = p.mean(axis=0), q.mean(axis=0)
    if m is AlignMode.TRANSLATION:
        return Alignment(mode=m, translation=mu_q - mu_p, count=len(p))
    # A 3x3 SVD written out rather than scipy's Rotation.align_vectors: it gives R and t together, keeps
    # scipy out of this module, and its singular values tell a collinear (undetermined) set apart.
    pc, qc = p - mu_p, q - mu_q
    s_p = np.linalg.svd(pc, compute_uv=False)
    if s_p[0] == 0.0 or s_p[1] <= _COLLINEAR_RATIO * s_p[0]:
        raise GeometryError(
            f"se3 alignment: the {len(p)} matched estimates are collinear, so the rotation about their line "
            "is undetermined; use translation alignment"
        )
    h = pc.T @ qc  # Umeyama Eq. 38 (up to 1/n): H = sum (p_i - mu_p)(q_i - mu_q)^T
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0  # Eq. 39-40: no reflection
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    spread = float(s_p[1] / s_p[0])
    return Alignment(mode=m, rotation=r, translation=mu_q - r @ mu_p, count=len(p), spread=spread)


@dataclass(frozen=True, slots=True)
class Overlap:
    """How the estimates met the truth.

    Attributes
    ----------
    time_column : str
        ``"t"`` (truth interpolated) or ``"epoch"`` (exact).
    n_estimates : int
        Rows of the estimate table.
    n_matched : int
        Rows with truth at their time (scored, or counted missing when they have no coordinates).
    n_no_estimate : int
        Matched rows with NaN coordinates.
    n_outside_span, n_in_gap : int
        Rows before the first or after the last truth sample of their tag; rows in a truth gap.
    n_without_truth : int
        Rows of a tag the truth does not have; ``without_truth`` names those tags (``tag_id=4``).
    t_offset, t_max_diff : float, s
        Added to the estimate times; the largest distance to each bracketing truth sample (NaN for epochs).
    t_max_diff_default : bool
        ``t_max_diff`` was derived from ``truth_interval``, the median truth sample interval (s).
    """

    time_column: str
    n_estimates: int
    n_matched: int
    n_no_estimate: int
    n_outside_span: int = 0
    n_in_gap: int = 0
    n_without_truth: int = 0
    without_truth: tuple[str, ...] = ()
    t_offset: float = 0.0
    t_max_diff: float = float("nan")
    t_max_diff_default: bool = False
    truth_interval: float = float("nan")

    def lines(self) -> list[str]:
        """The matching in words, for the terminal and the report."""
        if self.time_column == "epoch":
            head = "Matching: exact on 'epoch'."
        else:
            how, sign = "given", "-" if self.t_offset < 0 else "+"
            if self.t_max_diff_default:
                how = f"default {DEFAULT_T_MAX_DIFF_INTERVALS:g} x median truth interval"
                how += f" {self.truth_interval:.3g} s"
            head = (
                f"Matching: truth interpolated linearly per tag to t {sign} {abs(self.t_offset):.6g} s; both "
                f"bracketing truth samples within {self.t_max_diff:.4g} s ({how})."
            )
        tail = f" ({', '.join(self.without_truth)})" if self.without_truth else ""
        return [
            head,
            f"Estimates {self.n_estimates}: matched {self.n_matched} (of which {self.n_no_estimate} without "
            f"an estimate), outside the truth span {self.n_outside_span}, in truth gaps {self.n_in_gap}, "
            f"of tags without truth {self.n_without_truth}{tail}.",
        ]

    def as_dict(self) -> dict[str, object]:
        """Plain dictionary for JSON output."""
        return {
            "time_column": self.time_column,
            "n_estimates": self.n_estimates,
            "n_matched": self.n_matched,
            "n_no_estimate": self.n_no_estimate,
            "n_outside_span": self.n_outside_span,
            "n_in_gap": self.n_in_gap,
            "n_without_truth": self.n_without_truth,
            "without_truth": list(self.without_truth),
            "t_offset": self.t_offset,
            "t_max_diff": self.t_max_diff,
            "t_max_diff_default": self.t_max_diff_default,
            "truth_interval": self.truth_interval,
        }


def _py(v: object) -> object:
    return v.item() if isinstance(v, np.generic) else v


def _key_text(row: pd.Series, keys: Sequence[str]) -> str:
    """``epoch=3 tag_id=2`` (whole numbers without the ``.0`` a float column gives them)."""
    out = []
    for k in keys:
        v = row[k]
        out.append(f"{k}={int(v) if isinstance(v, float | np.floating) and float(v).is_integer() else v}")
    return " ".join(out)


def _label(cols: Sequence[str], key: object) -> str:
    kt = key if isinstance(key, tuple) else (key,)
    return " ".join(f"{c}={_py(v)}" for c, v in zip(cols, kt, strict=True))


def _check_unique(frame: pd.DataFrame, keys: Sequence[str], source: str, advice: str) -> None:
    dup = frame.duplicated(list(keys), keep=False)
    if dup.any():
        first = frame.loc[dup, list(keys)].iloc[0]
        raise DatasetError(
            f"{source}: {int(dup.sum())} rows share their ({', '.join(keys)}), e.g. "
            f"{_key_text(first, keys)}; {advice}"
        )


def _seconds(t: float) -> str:
    """A time to the microsecond without trailing zeros (absolute bag times need 16 digits)."""
    return f"{t:.6f}".rstrip("0").rstrip(".")


def _fixed(frame: pd.DataFrame, cols: Sequence[str] = ("x", "y", "z")) -> BoolArray:
    return np.asarray(np.isfinite(frame[list(cols)].to_numpy(np.float64)).all(axis=1))


def match_truth(
    estimates: pd.DataFrame,
    truth: pd.DataFrame,
    keys: Sequence[str],
    *,
    t_offset: float = 0.0,
    t_max_diff: float | None = None,
    source: str = "estimates",
    truth_source: str = "truth",
) -> tuple[pd.DataFrame, Overlap]:
    """Truth at every estimate: exact on ``epoch`` keys, interpolated (module docstring) on ``t`` keys.

    Parameters
    ----------
    estimates : DataFrame
        ``keys`` and ``x``, ``y``, ``z`` (m), numeric, without duplicate keys.
    truth : DataFrame
        ``keys`` and ``x``, ``y``, ``z`` (m).
    keys : sequence of str
        ``epoch`` or ``t`` first, then ``tag_id`` and any further columns (``flight``, ``channel``) that a
        truth trajectory is told apart by.
    t_offset, t_max_diff : float, s
        See :func:`interpolate_truth`; ``t`` keys only (``t_max_diff`` None: the default).
    source, truth_source : str
        Names of the two tables in error messages.

    Returns
    -------
    matched : DataFrame
        ``estimates`` with ``tx``, ``ty``, ``tz`` (truth, m; NaN where unmatched) and a bool ``_matched``.
    overlap : Overlap
    """
    tru = truth[[*keys, "x", "y", "z"]].rename(columns={"x": "tx", "y": "ty", "z": "tz"})
    if keys[0] == "epoch":
        return _match_exact(estimates, tru, list(keys), source, truth_source)
    return _match_interpolated(estimates, tru, list(keys), t_offset, t_max_diff, source, truth_source)


def _match_exact(
    fx: pd.DataFrame, tru: pd.DataFrame, keys: list[str], source: str, truth_source: str
) -> tuple[pd.DataFrame, Overlap]:
    _check_unique(tru, keys, truth_source, "give one truth row per fix")
    merged = fx.merge(tru, on=keys, how="left", validate="many_to_one", indicator=True)
    orphan = (merged["_merge"] == "left_only").to_numpy()
    if orphan.any():
        row = merged.loc[orphan].iloc[0]
        raise DatasetError(
            f"{source}: {int(orphan.sum())} fix(es) have no truth row, e.g. {_key_text(row, keys)}; the "
            f"truth must cover every fix (matched on {', '.join(keys)})"
        )
    merged = merged.drop(columns="_merge")
    merged["_matched"] = True
    return merged, Overlap("epoch", len(fx), len(fx), int((~_fixed(merged)).sum()))


def _match_interpolated(
    fx: pd.DataFrame,
    tru: pd.DataFrame,
    keys: list[str],
    t_offset: float,
    t_max_diff: float | None,
    source: str,
    truth_source: str,
) -> tuple[pd.DataFrame, Overlap]:
    track = keys[1:]  # tag_id [, flight, channel]
    tru = tru[np.isfinite(tru[["t", "tx", "ty", "tz"]].to_numpy(np.float64)).all(axis=1)]
    _check_unique(tru, keys, truth_source, "give one truth sample per time and tag")
    tracks: dict[tuple[object, ...], tuple[FloatArray, FloatArray]] = {}
    for k, rows in tru.sort_values("t", kind="stable").groupby(track, sort=True):
        kt = k if isinstance(k, tuple) else (k,)
        tt = rows["t"].to_numpy(np.float64)
        if tt.size < 2:
            raise DatasetError(
                f"{truth_source}: {_label(track, kt)} has {tt.size} sample in column 't' "
                f"(t={_seconds(tt[0])}); interpolating the truth needs at least 2 per tag"
            )
        tracks[tuple(_py(v) for v in kt)] = (tt, rows[["tx", "ty", "tz"]].to_numpy(np.float64))
    if not tracks:
        raise DatasetError(f"{truth_source}: no truth row with finite t, x, y, z")
    interval = float("nan")
    if t_max_diff is None:
        max_diff, interval = default_max_diff([tt for tt, _ in tracks.values()])
    else:
        max_diff = t_max_diff
    n = len(fx)
    ref = np.full((n, 3), np.nan)
    state = np.zeros(n, dtype=np.int64)  # 0 no truth, 1 matched, 2 outside, 3 gap
    tau = fx["t"].to_numpy(np.float64) + t_offset
    without: list[str] = []
    for k, idx in fx.groupby(track, sort=True).indices.items():
        kt = tuple(_py(v) for v in (k if isinstance(k, tuple) else (k,)))
        if kt not in tracks:
            without.append(_label(track, kt))
            continue
        m = interpolate_truth(*tracks[kt], tau[idx], max_diff)
        ref[idx] = m.positions
        state[idx] = np.where(m.matched, 1, np.where(m.outside, 2, 3))
    merged = fx.copy()
    merged[["tx", "ty", "tz"]] = ref
    merged["_matched"] = state == 1
    ov = Overlap(
        time_column="t",
        n_estimates=n,
        n_matched=int((state == 1).sum()),
        n_no_estimate=int(((state == 1) & ~_fixed(merged)).sum()),
        n_outside_span=int((state == 2).sum()),
        n_in_gap=int((state == 3).sum()),
        n_without_truth=int((state == 0).sum()),
        without_truth=tuple(without),
        t_offset=t_offset,
        t_max_diff=max_diff,
        t_max_diff_default=t_max_diff is None,
        truth_interval=interval,
    )
    if ov.n_matched == 0 and ov.n_without_truth == n:
        # No tag is in both: a question of ids, not of time.
        raise DatasetError(
            f"{source}: no tag of the estimates has truth in {truth_source}: the estimates hold "
            f"{', '.join(without)}, the truth {', '.join(_label(track, k) for k in tracks)}"
        )
    if ov.n_matched == 0:
        t_all = np.concatenate([tt for tt, _ in tracks.values()])
        raise DatasetError(
            f"{source}: none of the {n} estimates overlaps {truth_source} in column 't': the estimates span "
            f"{_seconds(tau.min())} to {_seconds(tau.max())} s (t_offset {t_offset:+.6g} s), the truth "
            f"{_seconds(t_all.min())} to {_seconds(t_all.max())} s; {ov.n_outside_span} outside its span, "
            f"{ov.n_in_gap} in gaps wider than t_max_diff {max_diff:.4g} s, {ov.n_without_truth} of tags "
            "without truth; check the time base and t_offset"
        )
    return merged, ov


#: A truth trajectory is taken as a tag's when that tag's estimate is the nearest to it at this share of the
#: times where several tags have one (two in three), and in the median. Below it the estimates' errors are
#: as large as the tags' separation (a formation flying close together), and the owner is not guessed.
OWNER_SHARE = 2.0 / 3.0


def truth_owners(
    truth: dict[str, tuple[npt.ArrayLike, npt.ArrayLike]],
    estimates: dict[int, tuple[npt.ArrayLike, npt.ArrayLike]],
) -> tuple[dict[str, int], dict[str, dict[int, tuple[float, float]]]]:
    """Which tag each truth trajectory belongs to, by which tag's estimates lie nearest to it.

    The truth is interpolated to each tag's estimate times (:func:`interpolate_truth`, gaps left out). At
    every time at which several tags have an estimate, the nearest one gets the vote. A source belongs to the
    tag that wins :data:`OWNER_SHARE` of those votes and lies nearest to it in the median, unless another
    source claims the same tag.

    Parameters
    ----------
    truth : source name -> (times (n,) s, positions (n, 3) m)
    estimates : tag id -> (times (N,) s, positions (N, 3) m, NaN rows allowed)

    Returns
    -------
    owners : source -> tag id, for the sources that have a clear owner
    found : source -> tag id -> (median distance m, share of the votes won), NaN where the tag has no
        estimate at a truth time
    """
    found: dict[str, dict[int, tuple[float, float]]] = {}
    owners: dict[str, int] = {}
    for source, (tt, tp) in truth.items():
        t_arr, p_arr = np.asarray(tt, dtype=np.float64), np.asarray(tp, dtype=np.float64)
        order = np.argsort(t_arr, kind="stable")
        t_arr, p_arr = t_arr[order], p_arr[order]
        keep = np.concatenate([[True], np.diff(t_arr) > 0]) & np.isfinite(p_arr).all(axis=1)
        t_arr, p_arr = t_arr[keep], p_arr[keep]
        near: dict[int, dict[float, float]] = {}  # tag -> estimate time -> distance
        for tag, (et, ep) in estimates.items():
            e_t, e_p = np.asarray(et, dtype=np.float64), np.asarray(ep, dtype=np.float64)
            near[tag] = {}
            if len(t_arr) < 2 or not len(e_t):
                continue
            match = interpolate_truth(t_arr, p_arr, e_t, default_max_diff([t_arr])[0])
            d = np.linalg.norm(e_p - match.positions, axis=1)
            ok = match.matched & np.isfinite(d)
            near[tag] = dict(zip(e_t[ok].tolist(), d[ok].tolist(), strict=True))
        wins = dict.fromkeys(near, 0)
        contests = dict.fromkeys(near, 0)
        for time in set().union(*(set(v) for v in near.values())) if near else set():
            there = sorted((v[time], tag) for tag, v in near.items() if time in v)
            if len(there) < 2:
                continue
            if there[0][0] < there[1][0]:  # a tie is nobody's
                wins[there[0][1]] += 1
            for _, tag in there:
                contests[tag] += 1
        found[source] = {
            tag: (
                float(np.median(list(v.values()))) if v else float("nan"),
                wins[tag] / contests[tag] if contests[tag] else float("nan"),
            )
            for tag, v in near.items()
        }
        clear = [tag for tag, (_, share) in found[source].items() if share >= OWNER_SHARE]
        medians = {tag: d for tag, (d, _) in found[source].items() if np.isfinite(d)}
        if len(clear) == 1 and min(medians, key=lambda tag: medians[tag]) == clear[0]:
            owners[source] = clear[0]
    claimed = [tag for tag in owners.values()]
    return {s: tag for s, tag in owners.items() if claimed.count(tag) == 1}, found
