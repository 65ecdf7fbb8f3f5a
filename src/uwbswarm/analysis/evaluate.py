"""Evaluate any set of estimates against truth: match them in time, align, compute every metric, plot.

Estimates are a table with a key column (``epoch`` or ``t``), ``tag_id``, ``x``, ``y``, ``z`` (m) and
optionally ``sigma_x, sigma_y, sigma_z`` (m), ``cov_xy, cov_xz, cov_yz`` (m^2), ``status`` and grouping
columns (``method``, ``channel``, ``flight``...), as ``uwbswarm solve`` writes them. Truth is a
:class:`~uwbswarm.io.tables.TruthTable`. Rows are matched on the key and ``tag_id``, plus ``channel`` and
``flight`` when both tables have them (in the Zhang campaign each channel was measured at a slightly
different true position).

Matching
    ``epoch`` on both sides: exact. A fix without truth is an error (it would otherwise vanish from the
    statistics); truth without a fix counts as a missing fix of every group.

    ``t`` on both sides: the truth is interpolated linearly, per tag, to ``t + t_offset`` of every estimate
    (:func:`~uwbswarm.analysis.align.interpolate_truth`), never across a gap: both bracketing truth samples
    must lie within ``t_max_diff`` (default :data:`~uwbswarm.analysis.align.DEFAULT_T_MAX_DIFF_INTERVALS`
    median truth intervals). Estimates outside the truth's span, in its gaps, or of a tag it lacks are
    counted in :class:`Overlap` and left out; a truth sample needs no estimate.

Alignment (``none``, ``translation``, ``se3``; :func:`~uwbswarm.analysis.align.fit_alignment`) is fitted
per tag and group over every matched estimate with coordinates, whatever its status, and applied to the
positions and covariances before the metrics.

Metrics: :class:`~uwbswarm.analysis.metrics.PositionMetrics` per group, per (group, tag) and per (group,
status), so that one sees whether the non-``OK`` flags mean something. A row with NaN coordinates is a
missing fix: counted, never in the errors. With ``sigma_*`` columns the coverage is the share of errors
inside their reported 95 % region::

    d^2 = e^T P^-1 e <= chi2_k(0.95)      k = 3: 7.815;  k = 2 (x, y of a 2-D run): 5.991

with P the full 3x3 from ``sigma_*`` and ``cov_*`` (correlations taken as 0 when there are no ``cov_*``,
which the result says). A run is 2-D when asked, or when every reported z variance is 0, or z is constant
per tag. A consistent estimator covers about 95 %; far less means that it is overconfident.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pandas as pd

from uwbswarm.analysis.align import (
    Alignment,
    AlignMode,
    Overlap,
    _check_unique,
    _fixed,
    _py,
    fit_alignment,
    match_truth,
)

# The text and the HTML report of an evaluation (re-exported here, where users have always found them).
from uwbswarm.analysis.evaluation_report import evaluation_text, metrics_table, write_evaluation_report
from uwbswarm.analysis.metrics import PositionMetrics, evaluate_positions
from uwbswarm.arrays import FloatArray
from uwbswarm.errors import ConfigError, DatasetError, GeometryError
from uwbswarm.estimate import CHI2_95, Status
from uwbswarm.io.tables import TruthTable, time_column

__all__ = [
    "CHI2_95",
    "Coverage",
    "Evaluation",
    "GroupMetrics",
    "KeyedAlignment",
    "evaluate_fixes",
    "evaluation_text",
    "metrics_table",
    "write_evaluation_report",
]

Key = tuple[tuple[str, object], ...]

_GROUP_CANDIDATES = ("flight", "method", "channel")
_JOIN_EXTRA = ("flight", "channel")
_SIGMA = ("sigma_x", "sigma_y", "sigma_z")
_COV = ("cov_xy", "cov_xz", "cov_yz")
_NOT_OK = "not OK"


# A covariance whose smallest eigenvalue is below this share of its largest is singular (not tested).
_SINGULAR_RATIO = 1e-12


@dataclass(frozen=True, slots=True)
class Coverage:
    """Share of errors inside their reported 95 % region (see the module docstring).

    Attributes
    ----------
    dims : int
        3, or 2 (x, y only) in a 2-D run.
    threshold : float
        The chi-square(dims) 0.95 quantile that d^2 is compared with.
    count : int
        Estimates tested: matched, with coordinates and a positive-definite covariance.
    inside : int
        Of those, the ones with d^2 <= threshold.
    n_no_covariance : int
        Estimates with coordinates whose covariance is NaN or singular (not tested).
    correlated : bool
        The covariance had ``cov_*`` columns; otherwise its off-diagonal terms were taken as 0.
    """

    dims: int
    threshold: float
    count: int
    inside: int
    n_no_covariance: int
    correlated: bool

    @property
    def share(self) -> float:
        """``inside / count``; NaN when nothing was tested."""
        return self.inside / self.count if self.count else float("nan")

    def as_dict(self) -> dict[str, object]:
        """Plain dictionary for JSON output."""
        return {
            "share": self.share,
            "inside": self.inside,
            "count": self.count,
            "n_no_covariance": self.n_no_covariance,
            "dims": self.dims,
            "threshold": self.threshold,
            "correlated": self.correlated,
        }


@dataclass(frozen=True, slots=True)
class GroupMetrics:
    """Metrics of one set of fixes (``key`` holds its column values, empty for all fixes)."""

    key: Key
    metrics: PositionMetrics
    coverage: Coverage | None = None

    @property
    def label(self) -> str:
        """Human-readable group name, e.g. ``method=wls channel=2``; ``all`` without groups."""
        return " ".join(f"{k}={v}" for k, v in self.key) or "all"

    def as_dict(self) -> dict[str, object]:
        """``{"group": {column: value}, <metrics>, "coverage": ...}`` for JSON output."""
        cov = self.coverage.as_dict() if self.coverage is not None else None
        return {"group": dict(self.key), **self.metrics.as_dict(), "coverage": cov}


@dataclass(frozen=True, slots=True)
class KeyedAlignment:
    """The alignment fitted for one (group, tag)."""

    key: Key
    alignment: Alignment

    @property
    def label(self) -> str:
        """E.g. ``method=wls tag_id=2``."""
        return " ".join(f"{k}={v}" for k, v in self.key)


@dataclass(frozen=True, slots=True)
class Evaluation:
    """Result of :func:`evaluate_fixes`.

    Attributes
    ----------
    groups : tuple of GroupMetrics
        One per group (one ``all`` without group columns).
    samples : DataFrame
        One row per matched fix: time, ``tag_id``, the matching and group columns, ``status`` if given,
        ``x, y, z`` (the fix after alignment, m), ``tx, ty, tz`` (the truth at it, m), ``err_authors``,
        ``err_3d``, ``err_xy``, ``err_z`` (m; NaN for a missing fix) and ``d2`` (the Mahalanobis distance
        squared; only with covariance columns).
    group_columns : tuple of str
    time_column : str
    tags : tuple of GroupMetrics
        One per (group, ``tag_id``).
    statuses : tuple of GroupMetrics
        One per (group, ``status``), ``OK`` first, then ``not OK`` (all other statuses together, when there
        are several) and each other status; empty without a ``status`` column.
    overlap : Overlap
    align : AlignMode
    alignments : tuple of KeyedAlignment
        One per (group, ``tag_id``); empty for ``none``.
    coverage_dims : int or None
        3 or 2 when the coverage was computed (``sigma_*`` columns), else None.
    """

    groups: tuple[GroupMetrics, ...]
    samples: pd.DataFrame
    group_columns: tuple[str, ...]
    time_column: str
    tags: tuple[GroupMetrics, ...]
    statuses: tuple[GroupMetrics, ...]
    overlap: Overlap
    align: AlignMode
    alignments: tuple[KeyedAlignment, ...]
    coverage_dims: int | None

    def matched_truth(self) -> TruthTable:
        """The truth at every matched fix, one row per (time, tag): the partner of :attr:`samples`."""
        cols = [self.time_column, "tag_id"]
        f = self.samples[[*cols, "tx", "ty", "tz"]].rename(columns={"tx": "x", "ty": "y", "tz": "z"})
        return TruthTable.from_frame(f.drop_duplicates(cols), source="matched truth")

    def as_dict(self) -> dict[str, object]:
        """Every figure of :func:`evaluation_text`, as plain containers for JSON output."""
        dims = self.coverage_dims
        return {
            "overlap": self.overlap.as_dict(),
            "align": self.align.value,
            "alignments": [{"group": dict(a.key), **a.alignment.as_dict()} for a in self.alignments],
            "coverage": None if dims is None else {"dims": dims, "threshold": CHI2_95[dims]},
            "groups": [g.as_dict() for g in self.groups],
            "tags": [g.as_dict() for g in self.tags],
            "statuses": [g.as_dict() for g in self.statuses],
        }


def _as_key(cols: Sequence[str], key: object) -> Key:
    kt = key if isinstance(key, tuple) else (key,)
    return tuple((c, _py(v)) for c, v in zip(cols, kt, strict=True))


def _at_rest(truth: TruthTable, fixes: pd.DataFrame, source: str, truth_source: str) -> TruthTable:
    """A truth table without times (one place per tag: nodes at rest, as a network's surveyed or mean
    mocap positions) as the truth at every key of the tag's estimates."""
    f = truth.frame
    counts = f["tag_id"].value_counts()
    if (counts > 1).any():
        tag = int(counts.index[counts > 1][0])
        raise DatasetError(
            f"{truth_source}: a truth table without 'epoch' or 't' holds one place per tag (nodes at rest); "
            f"tag {tag} has {int(counts[tag])} rows"
        )
    key = time_column(fixes, source)
    place = f.set_index("tag_id")[["x", "y", "z"]]
    rows = fixes.loc[fixes["tag_id"].isin(place.index), [key, "tag_id"]].drop_duplicates()
    if key == "t":
        # Interpolation needs two samples per tag: a tag estimated at one time gets a second a second on.
        one = rows.groupby("tag_id")[key].transform("nunique") == 1
        rows = pd.concat([rows, rows[one].assign(t=rows.loc[one, "t"] + 1.0)], ignore_index=True)
    out = rows.join(place, on="tag_id").sort_values([key, "tag_id"], kind="stable")
    return TruthTable.from_frame(out.reset_index(drop=True), source=truth_source)


def _key_column(fixes: pd.DataFrame, truth: pd.DataFrame, source: str, truth_source: str) -> str:
    """``epoch`` when both tables have it, else ``t`` when both have it; an error naming both otherwise."""
    have = [c for c in ("epoch", "t") if c in fixes.columns]
    want = [c for c in ("epoch", "t") if c in truth.columns]
    if not have:
        time_column(fixes, source)  # raises, naming the columns found
    for name in ("epoch", "t"):
        if name in have and name in want:
            return name
    raise DatasetError(
        f"{source} is keyed by {' and '.join(map(repr, have))} but {truth_source} by "
        f"{' and '.join(map(repr, want))}; both need 't' (truth interpolated to the estimate times) or "
        "both 'epoch' (matched exactly)"
    )


def _coerce(frame: pd.DataFrame, column: str, dtype: str, source: str) -> None:
    values = pd.to_numeric(frame[column], errors="coerce")
    bad = values.isna() & frame[column].notna()
    if bad.any():
        raise DatasetError(
            f"{source}: column {column!r} must be numeric; bad value {frame[column][bad].iloc[0]!r}"
        )
    if dtype == "int64":
        if values.isna().any() or not np.all(values == np.round(values)):
            row = int(np.flatnonzero(values.isna() | (values != np.round(values)))[0])
            value = frame[column].iloc[row]
            raise DatasetError(
                f"{source}: column {column!r} must hold whole numbers; row {row} has {value!r}"
            )
    frame[column] = values.astype(dtype)


def _check_statuses(status: pd.Series, source: str) -> None:
    """Every status is one of the estimate table's words (in any case), or its number (the
    :class:`~uwbswarm.estimate.Status` code); empty: none given."""
    known = {s.name for s in Status} | {str(int(s)) for s in Status}
    given = status.dropna().astype(str)
    unknown = sorted(set(given[~given.str.upper().isin(known)]))
    if unknown:
        raise DatasetError(
            f"{source}: status {unknown[0]!r} is not one of {', '.join(s.name for s in Status)}"
            + (f" ({len(unknown) - 1} other unknown values)" if len(unknown) > 1 else "")
        )


def _check_sigmas(frame: pd.DataFrame, source: str) -> None:
    """No sigma column holds a negative value (NaN: no covariance for that row)."""
    for name in (c for c in _SIGMA if c in frame.columns):
        _coerce(frame, name, "float64", source)
        s = frame[name].to_numpy(np.float64)
        negative = np.flatnonzero(s < 0)
        if len(negative):
            raise DatasetError(
                f"{source}: {name} {s[negative[0]]:g} at row {int(negative[0])} (and {len(negative) - 1} "
                "more) is negative; a sigma is 0 or more (m)"
            )


def _covariance(frame: pd.DataFrame, source: str) -> tuple[FloatArray, bool] | None:
    """``(N, 3, 3)`` covariances (m^2) from ``sigma_*`` and ``cov_*``, and whether ``cov_*`` were there."""
    for names in (_SIGMA, _COV):
        have = [c for c in names if c in frame.columns]
        if have and len(have) < 3:
            missing = [c for c in names if c not in have]
            raise DatasetError(f"{source}: has column(s) {have} but not {missing}; give all three or none")
    if _SIGMA[0] not in frame.columns:
        return None
    s = frame[list(_SIGMA)].to_numpy(np.float64)
    cov = np.zeros((len(frame), 3, 3))
    cov[:, [0, 1, 2], [0, 1, 2]] = s * s
    correlated = _COV[0] in frame.columns
    if correlated:
        c = frame[list(_COV)].to_numpy(np.float64)
        for (i, j), col in zip(((0, 1), (0, 2), (1, 2)), c.T, strict=True):
            cov[:, i, j] = cov[:, j, i] = col
    return cov, correlated


def _is_planar(frame: pd.DataFrame, cov: FloatArray | None) -> bool:
    """2-D run: every finite reported z variance is 0, or z is constant per tag (with >= 2 fixes)."""
    fixed = _fixed(frame)
    if cov is not None:
        pz = cov[fixed, 2, 2]
        pz = pz[np.isfinite(pz)]
        if pz.size and np.all(pz == 0.0):
            return True
    z = frame.loc[fixed].groupby("tag_id")["z"]
    counts, spread = z.count(), z.max() - z.min()
    return bool(len(counts) and (counts >= 2).any() and (spread[counts >= 2] == 0.0).all())


def _mahalanobis2(e: FloatArray, cov: FloatArray, dims: int) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """d^2 = e^T P^-1 e on the first ``dims`` axes, and where P is positive definite (d^2 NaN elsewhere)."""
    ek, pk = e[:, :dims], cov[:, :dims, :dims]
    ok: npt.NDArray[np.bool_] = np.asarray(np.isfinite(pk).all(axis=(1, 2)))
    if ok.any():
        w = np.linalg.eigvalsh(0.5 * (pk[ok] + np.swapaxes(pk[ok], 1, 2)))
        ok[ok] = w[:, 0] > _SINGULAR_RATIO * np.maximum(w[:, -1], 0.0)
    d2: FloatArray = np.full(len(e), np.nan)
    use = ok & np.isfinite(ek).all(axis=1)
    if use.any():
        sol = np.linalg.solve(pk[use], ek[use][:, :, None])[:, :, 0]
        d2[use] = np.einsum("ni,ni->n", ek[use], sol)
    return d2, ok


def _metrics(
    rows: pd.DataFrame, key: Key, dims: int | None, correlated: bool, n_pad: int = 0
) -> GroupMetrics:
    est = rows[["ax", "ay", "az"]].to_numpy(np.float64)
    ref = rows[["tx", "ty", "tz"]].to_numpy(np.float64)
    if n_pad:  # truth points never fixed count as missing fixes
        est = np.vstack([est, np.full((n_pad, 3), np.nan)])
        ref = np.vstack([ref, np.zeros((n_pad, 3))])
    coverage = None
    if dims is not None:
        fixed = rows["_fixed"].to_numpy(bool)
        cov_ok = rows["_cov_ok"].to_numpy(bool)
        d2 = rows["d2"].to_numpy(np.float64)
        coverage = Coverage(
            dims=dims,
            threshold=CHI2_95[dims],
            count=int(np.isfinite(d2).sum()),
            inside=int((d2 <= CHI2_95[dims]).sum()),
            n_no_covariance=int((fixed & ~cov_ok).sum()),
            correlated=correlated,
        )
    return GroupMetrics(key, evaluate_positions(est, ref), coverage)


def _count_unfixed(
    rows: pd.DataFrame, truth: pd.DataFrame, keys: Sequence[str], restrict: Sequence[str]
) -> int:
    # Truth rows of the rows' own tag/channel/flight only (a group is never expected to fix another channel).
    sub = truth
    for k in restrict:
        sub = sub[sub[k].isin(rows[k].unique())]
    have = set(rows[list(keys)].itertuples(index=False, name=None))
    want = set(sub[list(keys)].itertuples(index=False, name=None))
    return len(want - have)


def _unfixed_tags(
    rows: pd.DataFrame,
    truth: pd.DataFrame,
    keys: Sequence[str],
    groups: Sequence[str],
    dims: int | None,
    correlated: bool,
) -> tuple[GroupMetrics, ...]:
    out: list[GroupMetrics] = []
    parts = rows.groupby(list(groups), sort=True, dropna=False) if groups else [((), rows)]
    for k, sub in parts:
        own = truth
        for c in keys[2:]:  # the group's own channel/flight only, as in _count_unfixed
            own = own[own[c].isin(sub[c].unique())]
        fixed = set(sub["tag_id"].tolist())
        gkey = _as_key(groups, k) if groups else ()
        for tag, n in own.groupby("tag_id").size().items():
            if _py(tag) not in fixed:
                key = (*gkey, ("tag_id", _py(tag)))
                out.append(_metrics(sub.iloc[:0], key, dims, correlated, int(n)))
    return tuple(out)


def _sort_key(g: GroupMetrics) -> tuple[tuple[int, float, str], ...]:
    """Numbers in numeric order, then anything else by its text."""
    return tuple(
        (0, float(v), "") if isinstance(v, int | float) and not isinstance(v, bool) else (1, 0.0, str(v))
        for _, v in g.key
    )


def _per_status(
    rows: pd.DataFrame, groups: Sequence[str], dims: int | None, correlated: bool
) -> tuple[GroupMetrics, ...]:
    """Per group: ``OK``, then ``not OK`` (all others, when of several kinds), then each other status."""
    names_all = rows["status"].fillna("(none)").astype(str)
    ok_all = names_all.str.upper().eq("OK")
    out: list[GroupMetrics] = []
    parts = rows.groupby(list(groups), sort=True, dropna=False).indices.items() if groups else [((), None)]
    for k, idx in parts:
        sel = np.arange(len(rows)) if idx is None else idx
        sub, names, ok = rows.iloc[sel], names_all.iloc[sel], ok_all.iloc[sel]
        gkey = _as_key(groups, k) if groups else ()
        others = sorted(set(names[~ok]))
        picks = [(n, names.eq(n)) for n in sorted(set(names[ok]))]
        picks += [(_NOT_OK, ~ok)] if len(others) > 1 else []
        picks += [(n, names.eq(n)) for n in others]
        out += [_metrics(sub[m.to_numpy()], (*gkey, ("status", n)), dims, correlated) for n, m in picks]
    return tuple(out)


def evaluate_fixes(
    fixes: pd.DataFrame,
    truth: TruthTable,
    group_by: Sequence[str] | None = None,
    source: str = "fixes",
    truth_source: str = "truth",
    *,
    t_offset: float = 0.0,
    t_max_diff: float | None = None,
    align: str | AlignMode = AlignMode.NONE,
    planar: bool | None = None,
) -> Evaluation:
    """Match estimates to truth, align them, and compute :class:`PositionMetrics` per group, tag and status.

    Parameters
    ----------
    fixes : DataFrame
        ``epoch`` or ``t``, ``tag_id``, ``x``, ``y``, ``z`` (m), optional ``sigma_*`` (m), ``cov_*`` (m^2),
        ``status`` and group columns; any row order.
    truth : TruthTable
        The same key column as ``fixes``.
    group_by : sequence of str, optional
        Group columns; default those of ``flight``, ``method``, ``channel`` present in ``fixes``.
    source, truth_source : str
        Names of the estimates and of the truth in error messages.
    t_offset : float, s
        Added to the estimate times before matching (``t`` keys only).
    t_max_diff : float, s, optional
        Largest distance from an estimate to each bracketing truth sample (``t`` keys only); default
        :data:`~uwbswarm.analysis.align.DEFAULT_T_MAX_DIFF_INTERVALS` median truth intervals.
    align : AlignMode or {"none", "translation", "se3"}
        Rigid motion fitted per (group, tag) and applied to the estimates before the metrics.
    planar : bool, optional
        Coverage on x, y only (2-D run); default: detected (see the module docstring).

    Raises
    ------
    DatasetError
        Mismatched key columns, missing columns, duplicate estimate or truth rows, a truth tag with fewer
        than 2 samples (``t``), no overlap at all, an alignment that cannot be fitted.
    ConfigError
        ``t_offset`` / ``t_max_diff`` with ``epoch`` keys, or a non-positive ``t_max_diff``.
    """
    mode = AlignMode.parse(align)
    if not any(c in truth.frame.columns for c in ("epoch", "t")):
        truth = _at_rest(truth, fixes, source, truth_source)
    tcol = _key_column(fixes, truth.frame, source, truth_source)
    if not np.isfinite(t_offset):
        raise ConfigError(f"t_offset (--t-offset) is {t_offset} s; expected a finite number")
    if t_max_diff is not None and not (np.isfinite(t_max_diff) and t_max_diff > 0):
        raise ConfigError(f"t_max_diff (--t-max-diff) is {t_max_diff} s; expected a positive number")
    if tcol == "epoch" and (t_offset != 0.0 or t_max_diff is not None):
        raise ConfigError(
            f"t_offset and t_max_diff apply to 't' keys; {source} and {truth_source} are matched on 'epoch'"
        )
    missing = [c for c in ("tag_id", "x", "y", "z") if c not in fixes.columns]
    if missing:
        raise DatasetError(f"{source}: missing column(s) {missing}; found {list(fixes.columns)}")
    if not len(fixes):
        raise DatasetError(f"{source}: no estimates (the table holds no rows)")
    groups = tuple(group_by) if group_by is not None else tuple(c for c in _GROUP_CANDIDATES if c in fixes)
    bad = [g for g in groups if g not in fixes.columns]
    if bad:
        raise DatasetError(f"{source}: group column(s) {bad} not in {list(fixes.columns)}")
    keys = [tcol, "tag_id", *(c for c in _JOIN_EXTRA if c in truth.frame.columns and c in fixes.columns)]
    fx = fixes.copy()
    tru = truth.frame.copy()
    for frame, name in ((fx, source), (tru, truth_source)):
        _coerce(frame, tcol, "int64" if tcol == "epoch" else "float64", name)
        _coerce(frame, "tag_id", "int64", name)
        for c in "xyz":
            _coerce(frame, c, "float64", name)
    if tcol == "t" and not np.isfinite(fx["t"].to_numpy(np.float64)).all():
        row = int(np.flatnonzero(~np.isfinite(fx["t"].to_numpy(np.float64)))[0])
        raise DatasetError(f"{source}: column 't' has a missing or infinite value at row {row}")
    unique = list(dict.fromkeys([*keys, *groups]))
    hint = "give one estimate per time, tag and group"
    if "run" in fx.columns and "run" not in unique:
        hint += " (the fixes have a 'run' column: --group-by run evaluates each run)"
    _check_unique(fx, unique, source, hint)
    if "status" in fx.columns:
        _check_statuses(fx["status"], source)
    _check_sigmas(fx, source)
    fx = fx.sort_values(unique, kind="stable").reset_index(drop=True)
    merged, overlap = match_truth(
        fx, tru, keys, t_offset=t_offset, t_max_diff=t_max_diff, source=source, truth_source=truth_source
    )
    tru = tru[[*keys, "x", "y", "z"]].rename(columns={"x": "tx", "y": "ty", "z": "tz"})
    rows = merged.loc[merged["_matched"].to_numpy(bool)].reset_index(drop=True)
    rows["_fixed"] = _fixed(rows)
    est = rows[["x", "y", "z"]].to_numpy(np.float64)
    ref = rows[["tx", "ty", "tz"]].to_numpy(np.float64)
    cc = _covariance(rows, source)
    cov, correlated = (cc[0], cc[1]) if cc is not None else (None, False)

    # Alignment per (group, tag), over every matched fix with coordinates.
    align_cols = [*groups, "tag_id"]
    aligned = est.copy()
    alignments: list[KeyedAlignment] = []
    if mode is not AlignMode.NONE:
        for k, idx in rows.groupby(align_cols, sort=True, dropna=False).indices.items():
            key = _as_key(align_cols, k)
            try:
                al = fit_alignment(est[idx], ref[idx], mode)
            except GeometryError as err:
                raise DatasetError(f"{source}: {' '.join(f'{c}={v}' for c, v in key)}: {err}") from err
            aligned[idx] = al.apply(est[idx])
            if cov is not None:
                cov[idx] = al.apply_covariance(cov[idx])
            alignments.append(KeyedAlignment(key, al))
    rows[["ax", "ay", "az"]] = aligned
    e = aligned - ref

    dims: int | None = None
    if cov is not None:
        dims = 2 if (planar if planar is not None else _is_planar(rows, cov)) else 3
        d2, cov_ok = _mahalanobis2(e, cov, dims)
        rows["d2"], rows["_cov_ok"] = d2, cov_ok

    e3 = np.sqrt(np.sum(e * e, axis=1))
    status_col = ["status"] if "status" in rows.columns else []
    samples = rows[list(dict.fromkeys([*keys, *groups, *status_col]))].copy()
    samples[["x", "y", "z", "tx", "ty", "tz"]] = np.c_[aligned, ref]
    samples["err_authors"] = e3 / np.sqrt(3.0)
    samples["err_3d"] = e3
    samples["err_xy"] = np.hypot(e[:, 0], e[:, 1])
    samples["err_z"] = np.abs(e[:, 2])
    if dims is not None:
        samples["d2"] = rows["d2"]

    # A group of methods or runs is a whole estimate, which misses what it did not fix; a status is a part
    # of one: a truth point no fix reached has none, so no status group owns it (each counted the other
    # statuses' fixes as its missing ones).
    exact = tcol == "epoch" and "status" not in groups

    def per(cols: list[str], restrict: Sequence[str]) -> tuple[GroupMetrics, ...]:
        if not cols:
            pad = _count_unfixed(rows, tru, keys, restrict) if exact else 0
            return (_metrics(rows, (), dims, correlated, pad),)
        out = []
        for k, sub in rows.groupby(cols, sort=True, dropna=False):
            pad = _count_unfixed(sub, tru, keys, restrict) if exact else 0
            out.append(_metrics(sub, _as_key(cols, k), dims, correlated, pad))
        return tuple(out)

    group_metrics = per(list(groups), keys[2:])
    tag_metrics = per([*groups, "tag_id"], keys[1:])
    if exact:  # a tag that a group never fixed still gets its row, every truth point of it missing
        tag_metrics = tuple(
            sorted(tag_metrics + _unfixed_tags(rows, tru, keys, groups, dims, correlated), key=_sort_key)
        )
    status_metrics = _per_status(rows, groups, dims, correlated) if status_col else ()
    return Evaluation(
        groups=group_metrics,
        samples=samples,
        group_columns=groups,
        time_column=tcol,
        tags=tag_metrics,
        statuses=status_metrics,
        overlap=overlap,
        align=mode,
        alignments=tuple(alignments),
        coverage_dims=dims,
    )
