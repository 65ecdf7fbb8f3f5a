"""An evaluation as text and as an HTML report: the metrics tables, the alignment and coverage lines.

The evaluation itself is :func:`uwbswarm.analysis.evaluate.evaluate_fixes`; ``uwbswarm evaluate`` prints
:func:`evaluation_text` and writes :func:`write_evaluation_report`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

from uwbswarm.analysis.align import AlignMode, _label
from uwbswarm.analysis.metrics import Metric
from uwbswarm.analysis.report import ReportBuilder, ReportPaths, Table
from uwbswarm.estimate import CHI2_95

if TYPE_CHECKING:
    from uwbswarm.analysis.evaluate import Evaluation

__all__ = ["evaluation_text", "metrics_table", "write_evaluation_report"]


def metrics_table(
    evaluation: Evaluation,
    metrics: Sequence[str | Metric] = ("authors", "3d"),
    title: str = "",
    by: Literal["group", "tag", "status"] = "group",
) -> Table:
    """A table: one row per group (``by="group"``), per (group, tag) or per (group, status).

    Per metric its RMSE, mean, median and p95; then CEP50/CEP95, counts, and the 95 % coverage when known.
    """
    ms = [Metric.parse(m) for m in metrics]
    chosen = {"group": evaluation.groups, "tag": evaluation.tags, "status": evaluation.statuses}[by]
    extra = {"group": [], "tag": ["tag_id"], "status": ["status"]}[by]
    cols: list[str] = [*evaluation.group_columns, *extra] or ["fixes"]
    for m in ms:
        cols += [f"{m.value} RMSE (m)", f"{m.value} mean (m)", f"{m.value} median (m)", f"{m.value} p95 (m)"]
    cols += ["CEP50 (m)", "CEP95 (m)", "n", "missing"]
    if evaluation.coverage_dims is not None:
        cols += ["in 95 % (%)", "tested"]
    rows = []
    for g in chosen:
        row: list[object] = [v for _, v in g.key] or ["all"]
        for m in ms:
            s = g.metrics.summary(m)
            row += [s.rmse, s.mean, s.median, s.p95]
        s3 = g.metrics.e3d
        row += [g.metrics.cep50, g.metrics.cep95, s3.count, s3.n_missing]
        if g.coverage is not None:
            row += [100.0 * g.coverage.share, g.coverage.count]
        rows.append(tuple(row))
    return Table(columns=tuple(cols), rows=tuple(rows), title=title)


def _alignment_lines(evaluation: Evaluation) -> list[str]:
    if not evaluation.alignments:
        return ["Alignment: none."]
    lines = [
        f"Alignment {evaluation.align.value}, p -> R p + t fitted per tag over all its matched estimates:"
    ]
    for ka in evaluation.alignments:
        a = ka.alignment
        t = ", ".join(f"{round(float(v), 4) + 0.0:.4f}" for v in a.translation)  # no "-0.0000"
        rot = ""
        if a.mode is AlignMode.SE3:
            axis = ", ".join(f"{round(float(v), 3) + 0.0:.3f}" for v in a.axis)
            rot = f"rotation {a.angle:.5f} rad ({np.degrees(a.angle):.3f} deg) about ({axis}), "
        weak = (
            f"; nearly straight (off its line {100 * a.spread:.1f} % of its length): the rotation about "
            "it is weakly determined and absorbs errors"
            if a.weak
            else ""
        )
        lines.append(f"  {ka.label}: {rot}translation ({t}) m, {a.count} estimates{weak}")
    return lines


def _coverage_line(evaluation: Evaluation) -> str:
    dims = evaluation.coverage_dims
    if dims is None:
        return "Coverage: not computed (no sigma_x, sigma_y, sigma_z columns)."
    axes = "x, y (2-D run)" if dims == 2 else "x, y, z"
    corr = next((g.coverage.correlated for g in evaluation.groups if g.coverage is not None), False)
    what = "full covariance" if corr else "sigma_* only (no cov_* columns: correlations taken as 0)"
    untested = sum(g.coverage.n_no_covariance for g in evaluation.groups if g.coverage is not None)
    left = (
        f" {untested} estimates with a position but an empty or singular covariance are not tested."
        if untested
        else ""
    )
    return (
        f"Coverage: share of errors inside their reported 95 % region, d^2 = e^T P^-1 e <= "
        f"{CHI2_95[dims]:.3f} (chi-square({dims}) 0.95) on {axes}; {what}.{left}"
    )


def evaluation_text(
    evaluation: Evaluation, metrics: Sequence[str | Metric] = ("authors", "3d"), title: str = ""
) -> str:
    """Everything :func:`evaluate_fixes` found, as plain text (matching, alignment, coverage, tables)."""
    parts = [*evaluation.overlap.lines(), *_alignment_lines(evaluation), _coverage_line(evaluation), ""]
    parts.append(metrics_table(evaluation, metrics, title=title or "Position error per group").to_text())
    parts += ["", metrics_table(evaluation, metrics, title="Per tag", by="tag").to_text()]
    if evaluation.statuses:
        parts += ["", metrics_table(evaluation, metrics, title="Per status", by="status").to_text()]
    return "\n".join(parts)


def write_evaluation_report(
    evaluation: Evaluation,
    folder: str | Path,
    metrics: Sequence[str | Metric] = ("authors", "3d"),
    inputs: str = "",
) -> ReportPaths:
    """Write an HTML report (summary table, trajectories, CDFs and histograms per metric, xy vs z)."""
    from uwbswarm.analysis import figures

    rb = ReportBuilder(folder, title="uwbswarm evaluate")
    if inputs:
        rb.add_paragraph_top(f"Inputs: {inputs}.")
    for line in [*evaluation.overlap.lines(), *_alignment_lines(evaluation), _coverage_line(evaluation)]:
        rb.add_paragraph_top(line.strip())
    rb.set_summary(metrics_table(evaluation, metrics, title="Position error per group"))
    from uwbswarm.analysis.run_plots import fig_evaluation

    sec = rb.section("Trajectories and error in time")
    rb.add_figure(
        sec,
        fig_evaluation([(inputs or "fixes", evaluation)]),
        "trajectories",
        caption=(
            f"Data: {inputs or 'the given tables'}. Left: top view of every tag's estimates (colour) and the "
            "truth (black); middle: the 3d error against time; right: its CDF; one curve per tag."
        ),
    )
    sec = rb.section("Per tag and per status")
    rb.add_table(sec, metrics_table(evaluation, metrics, title="Per tag", by="tag"))
    if evaluation.statuses:
        rb.add_table(sec, metrics_table(evaluation, metrics, title="Per status", by="status"))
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
    return rb.write(summary=evaluation.as_dict())
