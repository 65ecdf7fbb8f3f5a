"""``uwbswarm evaluate``: position error metrics (and optionally a report) for any set of fixes."""

from __future__ import annotations

import argparse
import json

from uwbswarm.analysis.formation_keeping import DEFAULT_MIN_SEPARATION_M, DEFAULT_TOLERANCE_M
from uwbswarm.analysis.metrics import Metric
from uwbswarm.cli.common import add_format_option

__all__ = ["register"]


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``evaluate`` subcommand."""
    p = sub.add_parser(
        "evaluate",
        help="error metrics of fixes against truth",
        description=(
            "Match fixes (epoch|t, tag_id, x, y, z [, method, channel, flight]) to truth (epoch|t, tag_id, "
            "x, y, z) and print mean, median, p95, CEP50/CEP95 per group. Metrics: authors = sqrt(|e|^2/3) "
            "(Zhang et al. Eq. 10), 3d = |e|, xy = horizontal, z = vertical."
        ),
    )
    p.add_argument("--fixes", required=True, help="fixes table (.csv or .parquet)")
    p.add_argument("--truth", required=True, help="truth table (.csv or .parquet)")
    p.add_argument(
        "--metric",
        action="append",
        choices=[m.value for m in Metric],
        help="metric to show (repeatable; default authors and 3d)",
    )
    p.add_argument(
        "--group-by", action="append", help="group column (repeatable; default flight/method/channel)"
    )
    p.add_argument("-o", "--output", help="write an HTML report into this folder")
    p.add_argument(
        "--formation",
        action="store_true",
        help="also print formation keeping (distance, shape, centroid errors, separations) against the truth",
    )
    p.add_argument(
        "--tolerance", type=float, default=DEFAULT_TOLERANCE_M, help="formation shape tolerance in m"
    )
    p.add_argument(
        "--min-separation",
        type=float,
        default=DEFAULT_MIN_SEPARATION_M,
        help="near-collision threshold in m",
    )
    add_format_option(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    # Imported here, not at the top, so that --help starts at once.
    from uwbswarm.analysis.evaluate import evaluate_fixes, metrics_table, write_evaluation_report
    from uwbswarm.analysis.formation_keeping import formation_from_tables
    from uwbswarm.analysis.report import to_jsonable
    from uwbswarm.io.tables import TruthTable, read_table

    metrics = args.metric or ["authors", "3d"]
    fixes = read_table(args.fixes)
    truth = TruthTable.read(args.truth)
    ev = evaluate_fixes(
        fixes, truth, group_by=args.group_by, source=str(args.fixes), truth_source=str(args.truth)
    )
    table = metrics_table(ev, metrics, title=f"Position error of {args.fixes} against {args.truth}")
    formation = None
    if args.formation:
        formation = formation_from_tables(
            fixes,
            truth,
            args.group_by,
            tolerance=args.tolerance,
            min_separation=args.min_separation,
            source=str(args.fixes),
        )
    report = None
    if args.output:
        report = write_evaluation_report(ev, args.output, metrics, inputs=f"{args.fixes} vs {args.truth}")
    if args.format == "json":
        doc = {
            "groups": [{"group": dict(g.key), **g.metrics.as_dict()} for g in ev.groups],
            "report": str(report.index) if report else None,
        }
        if formation is not None:
            doc["formation"] = formation.as_records()
        print(json.dumps(to_jsonable(doc), indent=2, allow_nan=False))
    else:
        print(table.to_text())
        if formation is not None:
            print()
            print(formation.to_text())
        if report:
            print(f"report: {report.index}")
    return 0
