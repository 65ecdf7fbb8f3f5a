"""``uwbswarm demo``: the main job on the built-in default, with nothing to download or configure.

It simulates the Zhang et al. campaign and the seed-001 experiments with fixed seeds, takes them through the
real file formats and readers, runs every positioning method, writes a static HTML report and prints its
summary table and path. The work is :func:`uwbswarm.analysis.demo.run_demo`; this module only wires options,
progress bars and output.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, TypeVar

from uwbswarm.cli.common import add_format_option, progress, show_progress

__all__ = ["register"]

T = TypeVar("T")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``demo`` subcommand."""
    p = sub.add_parser(
        "demo",
        help="run the whole chain on simulated data and write an HTML report",
        description=(
            "Emulate a LinkTrack over a pseudo-terminal, simulate the Zhang et al. 2025 campaign (both "
            "environments) and the seed-001 experiments, write and read back the synthetic Data_set, run "
            "every positioning method and write a static HTML report."
        ),
    )
    p.add_argument("-o", "--output", default="report", help="report folder (default: report/)")
    p.add_argument("--quick", action="store_true", help="reduced size (for CI): fewer Monte Carlo runs")
    # The work and its default seed are imported when the command runs, so that --help starts at once.
    p.add_argument("--seed", type=int, default=None, help="master seed (default: the demo's fixed seed)")
    p.add_argument(
        "--keep-data",
        metavar="DIR",
        default=None,
        help="write the synthetic Data_set/ (with Synthetic_truth/) into DIR and keep it; by default it goes "
        "to a temporary folder that is removed at the end",
    )
    add_format_option(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from uwbswarm.analysis.demo import DEFAULT_SEED, run_demo
    from uwbswarm.analysis.report import to_jsonable

    def bar(items: Iterable[T], desc: str, total: int | None = None) -> Iterator[T]:
        return progress(items, args, desc, total)

    def stage(text: str) -> None:
        if not getattr(args, "quiet", False) and (show_progress(args) or args.format == "text"):
            print(f"uwbswarm demo: {text}", file=sys.stderr, flush=True)

    from uwbswarm.io.outputs import check_folder_output, write_folder

    check_folder_output(args.output)  # before any work
    runs: list[Any] = []

    def write(tmp: Path) -> list[Path]:
        runs.append(
            run_demo(
                tmp,
                quick=args.quick,
                seed=DEFAULT_SEED if args.seed is None else args.seed,
                progress=bar,
                on_stage=stage,
                keep_data=args.keep_data,
            )
        )
        return [runs[0].report.index]

    # The report goes to a temporary folder moved into place at the end: a failed run leaves the old one.
    (index,) = write_folder(args.output, write)
    result = runs[0]
    if args.format == "json":
        doc = {
            "report": str(index),
            "summary": result.summary.as_records(),
            "timings_s": result.timings_s,
            "total_s": result.total_s,
        }
        print(json.dumps(to_jsonable(doc), indent=2, allow_nan=False))
        return 0
    for table in result.tables:
        print(table.to_text())
        print()
    print(result.summary.to_text())
    print()
    kept = result.results.get("zhang_io", {}).get("data_set")
    if kept:
        print(f"synthetic Data_set: {kept}")
    print(f"report: {index}  ({result.total_s:.1f} s)")
    return 0
