"""Report sections of a :class:`~uwbswarm.analysis.campaign.CampaignAnalysis` (demo and validate)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from uwbswarm.analysis import figures, flight_figures
from uwbswarm.analysis.campaign import CampaignAnalysis, preprocessing_frame
from uwbswarm.analysis.flights import FlightAnalysis, MethodResult
from uwbswarm.analysis.formation_keeping import (
    DEFAULT_MIN_SEPARATION_M,
    DEFAULT_TOLERANCE_M,
    formation_table,
)
from uwbswarm.analysis.ranging_errors import stats_table
from uwbswarm.analysis.report import ReportBuilder, Section, Table

__all__ = ["add_campaign_sections", "best_estimators", "campaign_results", "method_table"]


def method_table(fa: FlightAnalysis, title: str = "") -> Table:
    """Per method: the authors' metric (mean, median, p95), 3-D mean, CEP50/95, xy and z means, time."""
    cols = (
        "method",
        "sqrt(|e|²/3) mean (m)",
        "median (m)",
        "p95 (m)",
        "3-D mean (m)",
        "CEP50 (m)",
        "CEP95 (m)",
        "xy mean (m)",
        "z mean (m)",
        "fixes",
        "time (s)",
    )
    rows: list[tuple[object, ...]] = []
    results: list[MethodResult] = list(fa.results)
    if fa.authors_stored is not None:
        results.append(fa.authors_stored)
    for r in results:
        m = r.metrics
        rows.append(
            (
                r.spec.label,
                m.authors.mean,
                m.authors.median,
                m.authors.p95,
                m.e3d.mean,
                m.cep50,
                m.cep95,
                m.xy.mean,
                m.z.mean,
                m.e3d.count,
                r.seconds,
            )
        )
    return Table(cols, tuple(rows), title=title or f"{fa.flight.label}: position error per method")


def _run_note(fa: FlightAnalysis) -> str:
    p, c, k = fa.flight.shape
    return (
        f"{fa.flight.environment}, {fa.flight.name}: {p} points x {c} channels {list(fa.flight.channels)} "
        f"x {k} "
        f"UAVs, {fa.flight.anchors.shape[0]} anchors; errors against the {fa.flight.reference_kind}; range "
        f"sigma {fa.flight.sigma_m:g} m for the weighted methods and the CRLB"
    )


#: Methods that fix each point on its own (no motion model, no other UAVs).
_PER_FIX = ("anchor-ref", "wls", "closed-form", "gn", "robust")


#: Methods drawn in the error-along-the-flight figure (the others are in the CDF and the histograms).
_ALONG_FLIGHT = ("anchor-ref", "robust", "coop", "smoother", "flight")


def _picked(fa: FlightAnalysis, keys: Sequence[str]) -> list[MethodResult]:
    have = {r.spec.key: r for r in fa.results}
    return [have[k] for k in keys if k in have]


def best_estimators(ca: CampaignAnalysis) -> list[str]:
    """One line per flight: the best method overall and the best per-fix method (authors' metric mean)."""
    lines = []
    for fa in ca.flights:
        if not fa.results:
            continue
        best = min(fa.results, key=lambda r: r.metrics.authors.mean)
        per_fix = [r for r in fa.results if r.spec.key in _PER_FIX]
        text = (
            f"{fa.flight.environment}, {fa.flight.label}: best {best.spec.label} "
            f"{best.metrics.authors.mean:.3f} m"
        )
        if per_fix:
            bf = min(per_fix, key=lambda r: r.metrics.authors.mean)
            text += f"; best per-fix solver {bf.spec.label} {bf.metrics.authors.mean:.3f} m"
        if any(r.spec.key == "anchor-ref" for r in fa.results):
            text += f"; the authors' LS {fa.result('anchor-ref').metrics.authors.mean:.3f} m"
        lines.append(text + ".")
    return lines


def _trajectory_figures(rb: ReportBuilder, sec: Section, fa: FlightAnalysis, data: str) -> None:
    """Trajectories, formation snapshots and the error along the flight of one flight."""
    fl = fa.flight
    planned = fl.planned if fl.planned is not None else fl.reference[:, 0]
    truth = fl.reference if fl.reference_kind == "true positions" else None
    have = {r.spec.key: r for r in fa.results}
    fixes = {have["robust"].spec.label + " (per fix)": have["robust"].fixes} if "robust" in have else {}
    track_keys = [k for k in ("flight", "smoother") if k in have][:1]
    tracks = {have[k].spec.label: have[k].fixes for k in track_keys}
    shown = ", ".join([*fixes, *tracks]) or "no estimates"
    p, c, k = fl.shape
    rb.add_figure(
        sec,
        flight_figures.fig_flight_trajectories(
            fl.anchors,
            planned,
            fixes=fixes,
            tracks=tracks,
            truth=truth,
            title=f"{fl.environment}, {fl.label}",
        ),
        f"trajectory_{fl.label}",
        title=f"Trajectories, {fl.label}",
        caption=(
            f"Data: {data}. {p} planned points (open circles, dashed) of each of the {k} UAVs (one colour "
            f"per UAV), the {fl.anchors.shape[0]} anchors (triangles, numbered as in the tables)"
            + (", the simulated true positions (grey +)" if truth is not None else "")
            + f" and the estimates: {shown}. Dots are every channel's fix ({c} per point); the line "
            "joins the tracker's positions (channel mean per point). Left: top view; right: side view along "
            "the flight's longer horizontal axis."
        ),
    )
    best = min(fa.results, key=lambda r: r.metrics.authors.mean) if fa.results else None
    if best is not None:
        pts = flight_figures.snapshot_points(p, 4)
        rb.add_figure(
            sec,
            flight_figures.fig_formation_snapshots(planned, best.fixes, pts, best.spec.label, times=fl.times),
            f"formation_snapshots_{fl.label}",
            title=f"Formation against the plan at {len(pts)} points, {fl.label}",
            caption=(
                f"Data: {data}. The planned formation (open circles) and the {best.spec.label} estimates "
                f"(dots, mean over the {c} channels), top view above and side view below, at points "
                f"{', '.join(f'{fl.times[i]:g}' for i in pts)}; each segment joins a UAV's planned point to "
                "its estimate. All panels of a row share one scale."
            ),
        )
    chosen = _picked(fa, _ALONG_FLIGHT)
    if chosen:
        rb.add_figure(
            sec,
            flight_figures.fig_error_along_flight(
                fl.times,
                {r.spec.label: r.errors_authors for r in chosen},
                ylabel="position error sqrt(|e|²/3) (m)",
            ),
            f"error_along_{fl.label}",
            title=f"Position error along the flight, {fl.label}",
            caption=(
                f"Data: {data}. Error against the {fl.reference_kind} per trajectory point: median over the "
                f"{c} channels and {k} UAVs (line) and 25-75 % band, for {len(chosen)} of the methods (all "
                "of them are in the CDF below)."
            ),
        )


def _flight_section(rb: ReportBuilder, fa: FlightAnalysis, data: str, note: str) -> None:
    sec = rb.section(f"Flight: {fa.flight.environment}, {fa.flight.label}", _run_note(fa) + ".")
    _trajectory_figures(rb, sec, fa, data)
    data_err = {r.spec.label: r.errors_authors.ravel() for r in fa.results}
    if fa.authors_stored is not None:
        data_err["stored fixes"] = fa.authors_stored.errors_authors.ravel()
    rb.add_figure(
        sec,
        figures.fig_error_cdf(data_err, xlabel="position error sqrt(|e|²/3) (m)"),
        f"cdf_{fa.flight.label}",
        title=f"CDF of the position error, {fa.flight.label}",
        caption=(
            f"Data: {data}. {_run_note(fa)}. One sample per point, channel and UAV; x axis up to the "
            "largest 99th percentile."
        ),
    )
    rb.add_table(sec, method_table(fa), fold=False)
    if note:
        rb.add_paragraph(sec, note)
    if fa.skipped:
        rb.add_paragraph(sec, "Not run: " + "; ".join(fa.skipped) + ".")
    rb.add_figure(
        sec,
        figures.fig_error_histograms(data_err, xlabel="sqrt(|e|²/3) (m)"),
        f"hist_{fa.flight.label}",
        title=f"Position error histograms per method, {fa.flight.label}",
        caption=(
            f"Data: {data}. One panel per method; shared bins from 0 to the pooled 98th percentile, larger "
            "errors in the last bin."
        ),
        fold=True,
    )
    rb.add_figure(
        sec,
        figures.fig_xy_vs_z(
            [r.spec.label for r in fa.results],
            [r.metrics.xy.mean for r in fa.results],
            [r.metrics.z.mean for r in fa.results],
        ),
        f"xy_z_{fa.flight.label}",
        title=f"Horizontal against vertical error, {fa.flight.label}",
        caption=f"Data: {data}. Mean |e_xy| and |e_z| per method.",
        fold=True,
    )
    chosen = _picked(fa, ("anchor-ref", "gn", "robust", "smoother", "coop"))
    p_count = fa.flight.shape[0]
    rb.add_figure(
        sec,
        figures.fig_error_vs_crlb(
            fa.flight.times,
            np.sqrt(np.mean(fa.crlb_rmse.reshape(p_count, -1) ** 2, axis=1)),
            {r.spec.label: r.errors_authors.reshape(p_count, -1) for r in chosen},
        ),
        f"crlb_{fa.flight.label}",
        title=f"Error against the CRLB, {fa.flight.label}",
        caption=(
            f"Data: {data}. CRLB of the reference point from the {fa.flight.anchors.shape[0]} anchors with "
            f"range sigma {fa.flight.sigma_m:g} m (uwbswarm.geometry.crlb), per-axis bound sqrt(tr/3) (RMS "
            "over the UAVs), against the RMS of the achieved sqrt(|e|²/3) over the channels and UAVs of each "
            "point."
        ),
    )


def add_campaign_sections(rb: ReportBuilder, ca: CampaignAnalysis, data: str, tracker_note: str = "") -> None:
    """Add the flight, formation, ranging and preprocessing sections of ``ca`` to ``rb``, figures first.

    ``data`` names the data in every caption (e.g. "shared copy of the Zhang 2025 dataset");
    ``tracker_note`` is a paragraph under each flight's method table (e.g. why the trackers score as they
    do on this data).
    """
    for fa in ca.flights:
        _flight_section(rb, fa, data, tracker_note)
    if ca.flights:
        sec = rb.section(
            "Formation keeping",
            "uwbswarm.coop.formation_report per channel's sequence of points against the planned formation: "
            "inter-UAV distance error, shape error after the best rigid alignment (Procrustes), centroid "
            f"error, smallest separation and pairs closer than {DEFAULT_MIN_SEPARATION_M:g} m, share of "
            f"points with a shape error within {DEFAULT_TOLERANCE_M:g} m.",
        )
        for fa, summaries in zip(ca.flights, ca.formation, strict=True):
            shown = [s for s in summaries if s.label not in ("planned formation", "true positions held")]
            held = next((s for s in summaries if s.label == "true positions held"), None)
            rb.add_figure(
                sec,
                flight_figures.fig_small_multiples(
                    fa.flight.times,
                    {s.label: s.shape_per_point for s in shown},
                    "shape error (m)",
                    reference=None if held is None else ("true positions held", held.shape_per_point),
                    ncols=5,
                ),
                f"formation_{fa.flight.label}",
                title=f"Shape error along the flight, {fa.flight.label}",
                caption=(
                    f"Data: {data}. One panel per method: RMS per-UAV residual after the best rigid "
                    "alignment onto the planned points, averaged over the channels, per trajectory point"
                    + (
                        "; grey: the shape error of the simulated true positions themselves (what a perfect "
                        "estimator would show)"
                        if held is not None
                        else ""
                    )
                    + "."
                ),
            )
            rb.add_table(sec, formation_table(fa, summaries), fold=True)
        sec = rb.section(
            "Position error per formation (Fig. 11 style)",
            "The authors' least squares re-implemented (anchor-referenced LS) and the robust default, per "
            "flight.",
        )
        for key in ("anchor-ref", "robust"):
            per = {
                f"{fa.flight.label}": fa.result(key).errors_authors.ravel()
                for fa in ca.flights
                if any(r.spec.key == key for r in fa.results)
            }
            if per:
                label = ca.flights[0].result(key).spec.label
                rb.add_figure(
                    sec,
                    figures.fig_error_histograms(per, xlabel="sqrt(|e|²/3) (m)"),
                    f"formations_{key}",
                    title=f"{label}: position error per formation",
                    caption=f"Data: {data}. Method: {ca.flights[0].result(key).spec.description}.",
                )
    if ca.ranging is not None:
        rg = ca.ranging
        sec = rb.section(
            "Ranging error (static tests)",
            f"Static two-node ranging tests ({data}): {rg.captures} captures decoded frame by frame (block "
            f"0, dis0 of every ANCHOR_FRAME0), {len(rg.samples)} ranges; error = measured - true distance. "
            "The raw decoded ranges are used as they are (the authors' plotting scripts add synthetic "
            "jitter; not reproduced here).",
        )
        rb.add_figure(
            sec,
            figures.fig_range_error_grid(rg.samples),
            "range_error_hist",
            title="Ranging error histograms per environment, condition and channel",
            caption=(
                f"Data: {data}, Technical_validation static tests, all distances pooled per channel. Method: "
                "histogram of measured - true range, bins shared per panel, multiples of the 1 cm wire "
                "resolution over the 0.5-99.5 % span (values outside counted in the legend)."
            ),
        )
        rb.add_figure(
            sec,
            figures.fig_range_error_by_distance(rg.samples),
            "range_error_hist_distance",
            title="Ranging error per true distance, per environment and condition",
            caption=(
                f"Data: {data}, Technical_validation static tests, channels pooled per distance. One violin "
                "per distance (its 1-99 % range, median marked); the tails beyond it are counted in the "
                "panel title."
            ),
        )
        rb.add_figure(
            sec,
            figures.fig_range_error_vs_distance(rg.samples),
            "range_error_vs_distance",
            title="Ranging error against distance",
            caption=f"Data: {data}. Median error per true distance, 5-95 % band; channels pooled.",
        )
        rb.add_table(
            sec, stats_table(rg.by_condition, ["environment", "condition"], "Per environment and condition")
        )
        rb.add_table(
            sec,
            stats_table(
                rg.by_channel, ["environment", "condition", "channel"], "Per environment, condition, channel"
            ),
            fold=True,
        )
        rb.add_table(
            sec,
            stats_table(
                rg.by_distance,
                ["environment", "condition", "true_m"],
                "Per environment, condition, distance (m)",
            ),
            fold=True,
        )
    if ca.preprocessing:
        sec = rb.section(
            "Preprocessing",
            "Along each flight's trajectory and per link (UAV, anchor) and channel: stale repeats of the "
            "previous point's value and jumps (more than 1.0 m from the median of the 2 neighbours on each "
            "side) are dropped; each channel's bias, the median LOS error of the static tests, is subtracted "
            "(uwbswarm.ranging.preprocess). Then the methods below are re-run on the result.",
        )
        rows = []
        for fa, fp in zip(ca.flights, ca.preprocessing, strict=True):
            for r in fp.analysis.results:
                raw = fa.result(r.spec.key).metrics.authors.mean
                rows.append(
                    (fa.flight.label, r.spec.label, raw, r.metrics.authors.mean, r.metrics.authors.mean - raw)
                )
        rb.add_table(
            sec,
            Table(
                ("flight", "method", "raw mean (m)", "preprocessed mean (m)", "change (m)"),
                tuple(rows),
                title="Effect on the position error, sqrt(|e|²/3)",
            ),
        )
        pf = preprocessing_frame(ca.preprocessing)
        rb.add_table(
            sec,
            Table(
                ("flight", "channel", "ranges", "stale", "jumps", "abnormal (%)", "bias removed (m)"),
                tuple(
                    (
                        r.flight,
                        int(r.channel),
                        int(r.ranges),
                        int(r.stale),
                        int(r.jumps),
                        r.abnormal_pct,
                        r.bias_m,
                    )
                    for r in pf.itertuples()
                ),
                title="What preprocessing changed",
            ),
            fold=True,
        )
    if ca.planned_only:
        rb.add_paragraph(
            rb.section("Flights without measurements"),
            "Planned trajectories only (their measurements are not in this copy): "
            + ", ".join(ca.planned_only)
            + ".",
        )


def campaign_results(ca: CampaignAnalysis) -> dict[str, Any]:
    """JSON-ready per flight and method metrics."""
    out: dict[str, Any] = {"flights": {}}
    for fa, summaries in zip(ca.flights, ca.formation, strict=True):
        entry = {r.spec.key: r.metrics.as_dict() for r in fa.results}
        if fa.authors_stored is not None:
            entry["stored"] = fa.authors_stored.metrics.as_dict()
        entry["formation"] = {
            fs.label: {
                "distance_rmse_m": fs.distance_rmse_m,
                "shape_error_m": fs.shape_error_m,
                "centroid_error_m": fs.centroid_error_m,
                "min_separation_m": fs.min_separation_m,
                "near_collisions": fs.near_collisions,
                "within_tolerance": fs.within_tolerance,
            }
            for fs in summaries
        }
        out["flights"][fa.flight.name] = entry
    for fp in ca.preprocessing:
        out["flights"][fp.flight]["preprocessed"] = {
            r.spec.key: r.metrics.as_dict() for r in fp.analysis.results
        }
    if ca.ranging is not None:
        out["ranging"] = ca.ranging.by_channel.to_dict(orient="records")
    out["biases_m"] = {str(e): {str(c): v for c, v in b.items()} for e, b in ca.biases.items()}
    return out
