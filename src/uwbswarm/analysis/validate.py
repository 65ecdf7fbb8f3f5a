"""The analysis of a real copy of the Zhang et al. 2025 dataset, next to the authors' published numbers.

:func:`run_validate` reads a ``Data_set/`` folder with the real reader (every flight it contains, and the
static ranging tests), runs :func:`~uwbswarm.analysis.campaign.analyze_campaign` with errors taken against
the planned points as the authors do, and writes the report. The summary table puts the authors' published
least-squares figures (their Fig. 11, from ``Technical_validation/Position_error``) beside the same method
re-implemented here, the fixes stored in the dataset, and the other methods.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from uwbswarm.analysis.campaign import CampaignAnalysis, analyze_campaign
from uwbswarm.analysis.campaign_report import add_campaign_sections, best_estimators, campaign_results
from uwbswarm.analysis.report import ReportBuilder, ReportPaths, Table
from uwbswarm.io import Flight, read_dataset

__all__ = ["PUBLISHED_LS", "ValidateResult", "run_validate", "validate_summary"]

#: The authors' published LS error per flight (mean, median, p95 of sqrt(|e|^2/3), m); outdoor flights only,
#: read from their Technical_validation/Position_error figures (840 samples per flight).
PUBLISHED_LS: dict[str, tuple[float, float, float]] = {
    "Flying_straight": (1.881, 1.419, 4.94),
    "Flying_climb": (1.153, 0.949, 2.21),
}


@dataclass(frozen=True, slots=True)
class ValidateResult:
    """What :func:`run_validate` produced.

    Attributes
    ----------
    report : ReportPaths
    summary : Table
    analysis : CampaignAnalysis
    timings_s : dict of str to float
    """

    report: ReportPaths
    summary: Table
    analysis: CampaignAnalysis
    timings_s: dict[str, float]


def validate_summary(ca: CampaignAnalysis) -> Table:
    """Per flight: published LS mean, our LS, stored fixes, robust, smoother, preprocessed best, best."""
    nan = float("nan")
    rows = []
    for fa, fp in zip(ca.flights, ca.preprocessing, strict=True):
        pub = PUBLISHED_LS.get(fa.flight.name)
        found = {r.spec.key: r.metrics.authors for r in fa.results}
        ls = found.get("anchor-ref")
        stored = fa.authors_stored.metrics.authors.mean if fa.authors_stored else nan
        everything = [(r.spec.label, r.metrics.authors.mean) for r in fa.results]
        everything += [
            (f"{r.spec.label} + preprocessing", r.metrics.authors.mean) for r in fp.analysis.results
        ]
        best = min(everything, key=lambda x: x[1])
        rows.append(
            (
                fa.flight.label,
                pub[0] if pub else nan,
                ls.mean if ls else nan,
                ls.median if ls else nan,
                ls.p95 if ls else nan,
                stored,
                found["robust"].mean if "robust" in found else nan,
                found["smoother"].mean if "smoother" in found else nan,
                found["flight"].mean if "flight" in found else nan,
                best[0],
                best[1],
            )
        )
    return Table(
        (
            "flight",
            "published LS mean (m)",
            "our LS mean (m)",
            "our LS median (m)",
            "our LS p95 (m)",
            "stored fixes mean (m)",
            "robust mean (m)",
            "RTS smoother mean (m)",
            "whole-flight smoother mean (m)",
            "best method",
            "best mean (m)",
        ),
        tuple(rows),
        title="Position error sqrt(|e|²/3) against the planned points, per flight",
    )


def run_validate(
    root: str | Path,
    output: str | Path,
    *,
    methods: Sequence[str] | None = None,
    progress: Callable[[Sequence[Flight], str], Iterable[Flight]] | None = None,
    read_progress: Callable[[int, int], None] | None = None,
    on_stage: Callable[[str], None] | None = None,
) -> ValidateResult:
    """Read ``root`` (a ``Data_set/`` folder), analyse it and write the report into ``output``."""
    say = on_stage or (lambda _t: None)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    say(f"reading {root}")
    ds = read_dataset(root, progress=read_progress)
    timings["read"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    say("analysing static tests and flights")
    data = f"real dataset at {Path(root)}"
    ca = analyze_campaign(ds, source=data, methods=methods, progress=progress)
    timings["analysis"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    say("writing the report")
    rb = ReportBuilder(output, title="uwbswarm validate: the Zhang et al. 2025 dataset")
    n_meas = sum(1 for f in ds.flights if f.measurements)
    rb.add_paragraph_top(
        f"Data: {Path(root)} ({len(ds.flights)} flight(s) found, {n_meas} with measurements; "
        f"{len(ds.static)} static ranging captures; {len(ds.problems)} reader problem(s)). Errors use the "
        "authors' metric sqrt(|p_hat - p|²/3) (their Eq. 10) against the planned points (Flying_path), 840 "
        "samples per flight (30 points x 4 channels x 7 UAVs). 'published' is the authors' figure; 'our LS' "
        "is their anchor-referenced least squares re-implemented in uwbswarm.solvers."
    )
    summary = validate_summary(ca)
    rb.set_summary(summary)
    rb.add_list_top(
        "What this page shows",
        [
            "First, per flight with measurements: the planned points and the estimates of every UAV (top and "
            "side view), the formation against the plan at four points, the error along the flight and its "
            "CDF; then each flight's table of every method next to the authors' own LS.",
            "Then formation keeping, the Fig. 11 style comparison, the static ranging tests and what "
            "preprocessing changes. Long tables are folded: click to open.",
            "Errors are against the planned points: on real data the UAVs' true positions are not known, so "
            "part of every error is the UAVs' own deviation from the plan.",
        ],
    )
    if ca.flights:
        rb.add_list_top("Which estimator is best where", best_estimators(ca))
    if ds.problems:
        sec = rb.section("Reader problems")
        for p in ds.problems[:50]:
            rb.add_paragraph(sec, str(p))
    add_campaign_sections(rb, ca, data)
    results = campaign_results(ca)
    results["published_ls"] = {
        k: {"mean": v[0], "median": v[1], "p95": v[2]} for k, v in PUBLISHED_LS.items()
    }
    timings["report"] = time.perf_counter() - t0
    paths = rb.write(summary={"timings_s": timings, **results}, meta={"data": str(root)})
    return ValidateResult(paths, summary, ca, timings)
