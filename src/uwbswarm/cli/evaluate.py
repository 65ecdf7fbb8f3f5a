"""``uwbswarm evaluate``: position error metrics (and optionally a report) for any set of fixes.

Estimates keyed by ``t`` are matched to truth at its own times (motion capture, RTK) by linear interpolation
per tag; ``epoch`` keys are matched exactly. A truth row with a NaN or infinite coordinate is a missing truth
sample, NaN and inf alike. ``-o`` (the report folder) is checked before any work and written into a
temporary folder renamed at the end. The work is :func:`uwbswarm.analysis.evaluate.evaluate_fixes`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from uwbswarm.analysis.align import DEFAULT_T_MAX_DIFF_INTERVALS, AlignMode
from uwbswarm.analysis.formation_keeping import DEFAULT_MIN_SEPARATION_M, DEFAULT_TOLERANCE_M
from uwbswarm.analysis.metrics import Metric
from uwbswarm.cli.bag import add_bag_options
from uwbswarm.cli.common import StoreOnce, add_format_option, check_positive

__all__ = ["register"]


class _OneTruth(StoreOnce):
    """``--truth`` once: several tags' pose sources go in one, comma-separated."""

    hint = "give one truth, with several pose sources of a bag comma-separated: BAG:/a/pose=5,/b/pose=6"


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``evaluate`` subcommand."""
    p = sub.add_parser(
        "evaluate",
        help="error metrics of fixes against truth",
        description=(
            "Match fixes (epoch|t, tag_id, x, y, z [, sigma_*, cov_*, status, method, channel, flight]) to "
            "truth (epoch|t, tag_id, x, y, z) and print RMSE, mean, median, p95, CEP50/CEP95 per group, tag "
            "and status, and the share of errors inside their reported 95 % region. With 't' keys the truth "
            "is interpolated linearly per tag to the estimate times, never across a gap; 'epoch' keys match "
            "exactly. A truth row with a NaN or infinite x, y or z is a missing truth sample (NaN and inf "
            "alike): with 'epoch' keys its fix counts as missing, with 't' keys the sample is left out of "
            "the interpolation. Metrics: authors = sqrt(|e|^2/3) (Zhang et al. Eq. 10), 3d = |e|, "
            "xy = horizontal, z = vertical."
        ),
    )
    p.add_argument(
        "--fixes",
        required=True,
        nargs="+",
        action="extend",
        metavar="FIXES",
        help="fixes table(s) (.csv, .parquet, .ndjson) or bag(s) that solve -o wrote (.bag, a ROS 2 "
        "bag folder); several files are each evaluated and drawn as one curve each in --plot",
    )
    p.add_argument(
        "--truth",
        required=True,
        action=_OneTruth,
        help="truth table (.csv or .parquet; without a time column, one place per tag: nodes at rest), or a "
        "bag and its pose sources: "
        "BAG:/vrpn_client_node/uwb_01/pose[=TAG][,SOURCE=TAG...] (a source without =TAG is the one "
        "estimated tag's, or among several the tag whose estimates lie clearly nearest it), or BAG with "
        "--map",
    )
    p.add_argument(
        "--metric",
        action="append",
        choices=[m.value for m in Metric],
        help="metric to show (repeatable; default authors and 3d)",
    )
    p.add_argument(
        "--group-by", action="append", help="group column (repeatable; default flight/method/channel)"
    )
    p.add_argument(
        "--t-offset",
        type=float,
        default=0.0,
        metavar="S",
        help="seconds added to the estimate times before matching ('t' keys; default 0)",
    )
    p.add_argument(
        "--t-max-diff",
        type=float,
        default=None,
        metavar="S",
        help=(
            "largest distance in s from an estimate to each of the two truth samples it is interpolated "
            f"between ('t' keys; default {DEFAULT_T_MAX_DIFF_INTERVALS:g} x the truth's median sample "
            "interval, stated in the output)"
        ),
    )
    p.add_argument(
        "--align",
        choices=[m.value for m in AlignMode],
        default=AlignMode.NONE.value,
        help=(
            "move the estimates onto the truth first, per tag, fitted over all its matched estimates: "
            "translation = remove the mean offset, se3 = best rotation + translation (default none)"
        ),
    )
    p.add_argument(
        "--2d",
        dest="planar",
        action="store_true",
        default=None,
        help="2-D run: coverage on x, y only (default: detected from a zero z variance or a constant z)",
    )
    p.add_argument("-o", "--output", help="write an HTML report into this folder")
    p.add_argument(
        "--plot",
        metavar="OUT",
        help="draw trajectories (estimate against truth), error against time and its CDF into OUT (.png, "
        ".svg, .pdf, or .html: one page that opens from disk); one curve per fixes file",
    )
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
    add_bag_options(p)
    add_format_option(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    check_positive("--tolerance", args.tolerance, "m")
    check_positive("--min-separation", args.min_separation, "m", least=0.0)
    # Imported here, not at the top, so that --help starts at once.
    from uwbswarm.analysis.report import to_jsonable
    from uwbswarm.cli.bag import split_bag_spec, truth_from_bag
    from uwbswarm.io.bags import is_bag
    from uwbswarm.io.estimates import read_estimates
    from uwbswarm.io.tables import TruthTable

    if args.plot is not None:
        from uwbswarm.analysis.run_plots import check_plot_path

        check_plot_path(args.plot)  # before any work: a bad path fails at once
    if args.output:
        from uwbswarm.io.outputs import check_folder_output

        check_folder_output(args.output)  # before any work: a bad -o fails at once
    metrics = args.metric or ["authors", "3d"]
    head, colon, topic = str(args.truth).partition(":")
    if colon and not topic.startswith("/") and is_bag(head):
        from uwbswarm.errors import ConfigError

        raise ConfigError(f"--truth {args.truth}: a pose topic starts with '/' (BAG:/{topic})")
    if is_bag(split_bag_spec(args.truth)[0]):
        tags: set[int] = set()
        tracks: dict[int, tuple[Any, Any]] = {}  # the first fixes file's, to find whose truth a pose is
        for path in args.fixes:
            frame = read_estimates(path)
            tags |= {int(t) for t in frame["tag_id"].unique()} if "tag_id" in frame.columns else set()
            if not tracks and {"t", "tag_id", "x", "y", "z"} <= set(frame.columns):
                for tag, rows in frame.groupby("tag_id"):
                    tracks[int(tag)] = (rows["t"].to_numpy(float), rows[["x", "y", "z"]].to_numpy(float))
        truth, said = truth_from_bag(args.truth, args, sorted(tags), tracks)
        for note in said:
            print(f"uwbswarm evaluate: {note}", file=sys.stderr)
    else:
        truth = TruthTable.read(args.truth)
    many = len(args.fixes) > 1
    docs, texts, runs = [], [], []
    for path in args.fixes:
        ev, doc, text = _evaluate_one(args, path, truth, metrics, many)
        docs.append(doc)
        texts.append(text)
        runs.append((Path(path).stem if many else str(path), ev))
    if args.plot is not None:
        plotted = _plot(args, runs, texts)
        for doc in docs:
            doc["plot"] = str(plotted)
    if args.format == "json":
        out = docs[0] if not many else {"runs": docs}
        print(json.dumps(to_jsonable(out), indent=2, allow_nan=False))
    else:
        print("\n\n".join(texts))
        if args.plot is not None:
            print(f"plot: {args.plot}")
    return 0


def _plot(args: argparse.Namespace, runs: list[tuple[str, Any]], texts: list[str]) -> Path:
    from uwbswarm.analysis.run_plots import fig_evaluation, save_plot

    metric = "3d" if not args.metric else ("3d" if "3d" in args.metric else args.metric[0])
    names = ", ".join(str(f) for f in args.fixes)
    caption = (
        f"Data: {names} against {args.truth} (align {args.align}). Left: top view of every tag's estimates "
        f"(colour) and the truth (black); middle: the {metric} error against time; right: its CDF. One "
        + ("curve per fixes file (mean over the tags in time)." if len(runs) > 1 else "curve per tag.")
    )
    return save_plot(
        fig_evaluation(runs, metric=metric),
        args.plot,
        title=f"uwbswarm evaluate: {names}",
        caption=caption,
        table="\n\n".join(texts),
    )


def _evaluate_one(
    args: argparse.Namespace, path: str, truth: Any, metrics: list[str], many: bool
) -> tuple[Any, dict[str, Any], str]:
    """Evaluate one fixes file: the evaluation, its JSON document and its text."""
    from uwbswarm.analysis.evaluate import evaluate_fixes, evaluation_text, write_evaluation_report
    from uwbswarm.analysis.formation_keeping import formation_from_tables
    from uwbswarm.io.estimates import read_estimates

    fixes = read_estimates(path)
    ev = evaluate_fixes(
        fixes,
        truth,
        group_by=args.group_by,
        source=str(path),
        truth_source=str(args.truth),
        t_offset=args.t_offset,
        t_max_diff=args.t_max_diff,
        align=args.align,
        planar=args.planar,
    )
    formation = None
    if args.formation:
        # With 't' keys the truth's own times never equal the fixes': use it as matched (interpolated).
        matched = ev.time_column == "t"
        formation = formation_from_tables(
            ev.samples if matched else fixes,
            ev.matched_truth() if matched else truth,
            args.group_by,
            tolerance=args.tolerance,
            min_separation=args.min_separation,
            source=str(path),
        )
    report = None
    if args.output:  # into a temporary folder renamed at the end: a failed run leaves no half report
        from uwbswarm.io.outputs import write_folder

        folder = Path(args.output) / Path(path).stem if many else Path(args.output)
        inputs = f"{path} vs {args.truth}"
        (index,) = write_folder(
            folder, lambda tmp: [write_evaluation_report(ev, tmp, metrics, inputs=inputs).index]
        )
        report = index
    doc: dict[str, Any] = {**ev.as_dict(), "report": str(report) if report else None}
    if many:
        doc = {"fixes": str(path), **doc}
    if formation is not None:
        doc["formation"] = formation.as_records()
    parts = [evaluation_text(ev, metrics, title=f"Position error of {path} against {args.truth}")]
    if formation is not None:
        parts += ["", formation.to_text()]
    if report:
        parts.append(f"report: {report}")
    return ev, doc, "\n".join(parts)
