"""Evaluate any set of fixes against truth: join the tidy tables, compute every metric per group, plot.

Fixes are a table with a time column (``epoch`` or ``t``), ``tag_id``, ``x``, ``y``, ``z`` (m) and optional
grouping columns (``method``, ``channel``, ``flight``...). Truth is a :class:`~uwbswarm.io.tables.TruthTable`.
Rows are matched on (time, tag_id), plus ``channel`` and ``flight`` when both tables have them (in the Zhang
campaign each channel was measured at a slightly different true position); a fix without truth is an error
(it would otherwise vanish from the statistics), truth without a fix counts as a missing fix of every group.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from uwbswarm.analysis.metrics import Metric, PositionMetrics, evaluate_positions
from uwbswarm.analysis.report import ReportBuilder, ReportPaths, Table
from uwbswarm.errors import DatasetError
from uwbswarm.io.tables import TruthTable, time_column

__all__ = [
    "Evaluation",
    "GroupMetrics",
    "evaluate_fixes",
    "metrics_table",
    "write_evaluation_report",
]

_GROUP_CANDIDATES = ("flight", "method", "channel")
_JOIN_EXTRA = ("flight", "channel")


@dataclass(frozen=True, slots=True)
class GroupMetrics:
    """Metrics of one group of fixes (``key`` holds the group column values, empty for all fixes)."""

    key: tuple[tuple[str, object], ...]
    metrics: PositionMetrics

    @property
    def label(self) -> str:
        """Human-readable group name, e.g. ``method=wls channel=2``; ``all`` without groups."""
        return " ".join(f"{k}={v}" for k, v in self.key) or "all"


@dataclass(frozen=True, slots=True)
class Evaluation:
    """Result of :func:`evaluate_fixes`.

    Attributes
    ----------
    groups : tuple of GroupMetrics
    samples : DataFrame
        One row per fix: time, ``tag_id``, group columns, and ``err_authors``, ``err_3d``, ``err_xy``,
        ``err_z`` (m; NaN for a missing fix).
    group_columns : tuple of str
    time_column : str
    """

    groups: tuple[GroupMetrics, ...]
    samples: pd.DataFrame
    group_columns: tuple[str, ...]
    time_column: str


def _key_text(row: pd.Series, keys: Sequence[str]) -> str:
    """``epoch=3 tag_id=2`` (whole numbers without the ``.0`` a float column gives them)."""
    out = []
    for k in keys:
        v = row[k]
        out.append(f"{k}={int(v) if isinstance(v, float | np.floating) and float(v).is_integer() else v}")
    return " ".join(out)


def evaluate_fixes(
    fixes: pd.DataFrame,
    truth: TruthTable,
    group_by: Sequence[str] | None = None,
    source: str = "fixes",
    truth_source: str = "truth",
) -> Evaluation:
    """Match fixes to truth and compute :class:`PositionMetrics` per group.

    Parameters
    ----------
    fixes : DataFrame
        Time column, ``tag_id``, ``x``, ``y``, ``z`` (m), optional group columns.
    truth : TruthTable
        Same time column kind as ``fixes``.
    group_by : sequence of str, optional
        Group columns; default those of ``flight``, ``method``, ``channel`` present in ``fixes``.
    source, truth_source : str
        Names of the fixes and of the truth in error messages.
    """
    tcol = time_column(fixes, source)
    ttcol = truth.time_column if hasattr(truth, "time_column") else time_column(truth.frame)
    if tcol != ttcol:
        raise DatasetError(f"{source}: time column {tcol!r} but truth uses {ttcol!r}; they must match")
    missing = [c for c in ("tag_id", "x", "y", "z") if c not in fixes.columns]
    if missing:
        raise DatasetError(f"{source}: missing column(s) {missing}; found {list(fixes.columns)}")
    groups = tuple(group_by) if group_by is not None else tuple(c for c in _GROUP_CANDIDATES if c in fixes)
    bad = [g for g in groups if g not in fixes.columns]
    if bad:
        raise DatasetError(f"{source}: group column(s) {bad} not in {list(fixes.columns)}")
    keys = [tcol, "tag_id", *(c for c in _JOIN_EXTRA if c in truth.frame.columns and c in fixes.columns)]
    tru = truth.frame[[*keys, "x", "y", "z"]].rename(columns={"x": "tx", "y": "ty", "z": "tz"})
    dup = tru.duplicated(keys, keep=False)
    if dup.any():
        first = tru.loc[dup, keys].iloc[0]
        raise DatasetError(
            f"{truth_source}: {int(dup.sum())} rows share their ({', '.join(keys)}), e.g. "
            f"{_key_text(first, keys)}; give one truth row per fix"
        )
    fx = fixes.copy()
    fx["tag_id"] = fx["tag_id"].astype(np.int64)
    merged = fx.merge(tru, on=keys, how="left", validate="many_to_one")
    orphan = merged["tx"].isna()
    if orphan.any():
        row = merged.loc[orphan].iloc[0]
        raise DatasetError(
            f"{source}: {int(orphan.sum())} fix(es) have no truth row, e.g. {_key_text(row, keys)}; the "
            f"truth must cover every fix (matched on {', '.join(keys)})"
        )
    est = merged[["x", "y", "z"]].to_numpy(np.float64)
    ref = merged[["tx", "ty", "tz"]].to_numpy(np.float64)
    e = est - ref
    e3 = np.sqrt(np.sum(e * e, axis=1))
    samples = merged[[tcol, "tag_id", *groups]].copy()
    samples["err_authors"] = e3 / np.sqrt(3.0)
    samples["err_3d"] = e3
    samples["err_xy"] = np.hypot(e[:, 0], e[:, 1])
    samples["err_z"] = np.abs(e[:, 2])
    out: list[GroupMetrics] = []
    if groups:
        for key, rows in merged.groupby(list(groups), sort=True):
            kt = key if isinstance(key, tuple) else (key,)
            fixed = rows[["x", "y", "z"]].to_numpy(np.float64)
            want = rows[["tx", "ty", "tz"]].to_numpy(np.float64)
            # Truth points this group never fixed count as missing fixes of the group.
            n_gap = _count_unfixed(rows, tru, keys)
            if n_gap:
                fixed = np.vstack([fixed, np.full((n_gap, 3), np.nan)])
                want = np.vstack([want, np.zeros((n_gap, 3))])
            metrics = evaluate_positions(fixed, want)
            out.append(GroupMetrics(tuple((g, _py(v)) for g, v in zip(groups, kt, strict=True)), metrics))
    else:
        n_gap = _count_unfixed(merged, tru, keys)
        fixed = np.vstack([est, np.full((n_gap, 3), np.nan)])
        want = np.vstack([ref, np.zeros((n_gap, 3))])
        out.append(GroupMetrics((), evaluate_positions(fixed, want)))
    return Evaluation(groups=tuple(out), samples=samples, group_columns=groups, time_column=tcol)


def _py(v: object) -> object:
    return v.item() if isinstance(v, np.generic) else v


def _label(cols: Sequence[str], key: object) -> str:
    kt = key if isinstance(key, tuple) else (key,)
    return " ".join(f"{c}={_py(v)}" for c, v in zip(cols, kt, strict=True))


def _count_unfixed(rows: pd.DataFrame, truth: pd.DataFrame, keys: Sequence[str]) -> int:
    # Truth rows of the group's own channel/flight only (a group is never expected to fix another channel).
    sub = truth
    for k in keys[2:]:
        sub = sub[sub[k].isin(rows[k].unique())]
    have = set(rows[list(keys)].itertuples(index=False, name=None))
    want = set(sub[list(keys)].itertuples(index=False, name=None))
    return len(want - have)


def metrics_table(
    evaluation: Evaluation, metrics: Sequence[str | Metric] = ("authors", "3d"), title: str = ""
) -> Table:
    """A table: one row per group; per metric its mean, median and p95; then CEP50/CEP95 and counts."""
    ms = [Metric.parse(m) for m in metrics]
    cols: list[str] = [*evaluation.group_columns] or ["fixes"]
    for m in ms:
        cols += [f"{m.value} mean (m)", f"{m.value} median (m)", f"{m.value} p95 (m)"]
    cols += ["CEP50 (m)", "CEP95 (m)", "n", "missing"]
    rows = []
    for g in evaluation.groups:
        row: list[object] = [v for _, v in g.key] or ["all"]
        for m in ms:
            s = g.metrics.summary(m)
            row += [s.mean, s.median, s.p95]
        s3 = g.metrics.e3d
        row += [g.metrics.cep50, g.metrics.cep95, s3.count, s3.n_missing]
        rows.append(tuple(row))
    return Table(columns=tuple(cols), rows=tuple(rows), title=title)


def write_evaluation_report(
    evaluation: Evaluation,
    folder: str | Path,
    metrics: Sequence[str | Metric] = ("authors", "3d"),
    inputs: str = "",
) -> ReportPaths:
    """Write an HTML report (summary table, CDFs and histograms per metric, xy vs z) into ``folder``."""
    from uwbswarm.analysis import figures

    rb = ReportBuilder(folder, title="uwbswarm evaluate")
    if inputs:
        rb.add_paragraph_top(f"Inputs: {inputs}.")
    rb.set_summary(metrics_table(evaluation, metrics, title="Position error per group"))
    cols = list(evaluation.group_columns)
    what = inputs or "the given tables"
    for m in [Metric.parse(x) for x in metrics]:
        sec = rb.section(f"Metric {m.value}")
        col = f"err_{m.value}"
        if cols:
            data = {
                _label(cols, k): grp[col].to_numpy(np.float64)
                for k, grp in evaluation.samples.groupby(cols, sort=True)
            }
        else:
            data = {"all": evaluation.samples[col].to_numpy(np.float64)}
        xl = f"{m.value} error (m)"
        rb.add_figure(
            sec,
            figures.fig_error_cdf(data, xlabel=xl),
            f"cdf_{m.value}",
            caption=f"Empirical CDF of the {m.value} error per group; data: {what}.",
        )
        rb.add_figure(
            sec,
            figures.fig_error_histograms(data, xlabel=xl),
            f"hist_{m.value}",
            caption=f"Histogram of the {m.value} error per group (shared bins); data: {what}.",
        )
    sec = rb.section("Horizontal against vertical error")
    rb.add_figure(
        sec,
        figures.fig_xy_vs_z(
            [g.label for g in evaluation.groups],
            [g.metrics.xy.mean for g in evaluation.groups],
            [g.metrics.z.mean for g in evaluation.groups],
        ),
        "xy_vs_z",
        caption="Mean horizontal and vertical error per group.",
    )
    return rb.write(
        summary={"groups": [{"group": g.label, **g.metrics.as_dict()} for g in evaluation.groups]}
    )
