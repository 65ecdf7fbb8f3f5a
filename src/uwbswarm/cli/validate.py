"""``uwbswarm validate``: the full analysis on a real copy of the Zhang et al. 2025 dataset."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from uwbswarm.analysis.flights import METHODS
from uwbswarm.cli.common import add_format_option, bar_size, progress, show_progress

__all__ = ["register"]

T = TypeVar("T")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``validate`` subcommand."""
    p = sub.add_parser(
        "validate",
        help="analyse a real Zhang 2025 Data_set and compare with the authors' numbers",
        description=(
            "Read a Data_set/ folder (whatever flights it contains, and the static ranging tests), analyse "
            "the "
            "ranging errors, preprocess, run every positioning method against the planned points and write "
            "an "
            "HTML report; the summary puts the authors' published LS figures next to ours."
        ),
    )
    p.add_argument("dataset", help="the Data_set/ folder")
    p.add_argument(
        "-o", "--output", default="report-validate", help=("report folder (default: report-validate/)")
    )
    p.add_argument(
        "--method",
        action="append",
        choices=[m.key for m in METHODS],
        help="positioning method to run (repeatable; default all)",
    )
    add_format_option(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    # Imported here, not at the top, so that --help starts at once.
    from uwbswarm.analysis.campaign_report import campaign_results
    from uwbswarm.analysis.report import to_jsonable
    from uwbswarm.analysis.validate import run_validate

    bars = show_progress(args)

    def wrap(items: Sequence[T], desc: str) -> Iterable[T]:
        return progress(items, args, desc, len(items))

    def stage(text: str) -> None:
        if not getattr(args, "quiet", False) and args.format == "text":
            print(f"uwbswarm validate: {text}", file=sys.stderr, flush=True)

    read_bar = None
    if bars:
        from tqdm import tqdm

        read_bar = tqdm(desc="reading files", file=sys.stderr, leave=False, unit="file", **bar_size())

    def read_progress(done: int, total: int) -> None:
        if read_bar is not None:
            read_bar.total = total
            read_bar.n = done
            read_bar.refresh()

    from uwbswarm.io.outputs import check_folder_output, write_folder

    check_folder_output(args.output)  # before any work
    runs: list[Any] = []

    def write(tmp: Path) -> list[Path]:
        runs.append(
            run_validate(
                args.dataset,
                tmp,
                methods=args.method,
                progress=wrap,
                read_progress=read_progress,
                on_stage=stage,
            )
        )
        return [runs[0].report.index]

    try:
        # The report goes to a temporary folder moved into place at the end: a failed run leaves the old one.
        (index,) = write_folder(args.output, write)
        result = runs[0]
    finally:
        if read_bar is not None:
            read_bar.close()
    if args.format == "json":
        doc = {
            "report": str(index),
            "summary": result.summary.as_records(),
            "timings_s": result.timings_s,
            "results": campaign_results(result.analysis),
        }
        print(json.dumps(to_jsonable(doc), indent=2, allow_nan=False))
        return 0
    print(result.summary.to_text())
    print()
    print(f"report: {index}  ({sum(result.timings_s.values()):.1f} s)")
    return 0
