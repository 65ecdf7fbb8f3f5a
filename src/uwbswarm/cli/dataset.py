"""``uwbswarm dataset``: check, summarise and convert a Zhang et al. 2025 ``Data_set/`` folder.

- ``uwbswarm dataset check Data_set`` walks the whole tree and prints every problem (exit 1 if any);
- ``uwbswarm dataset info Data_set`` summarises what is on disk;
- ``uwbswarm dataset convert Data_set -o DIR`` writes the tidy CSV/Parquet tables and TUM trajectories,
  into a temporary folder beside ``DIR`` that is moved into place at the end (a failure leaves ``DIR`` as it
  was). Non-finite positions, and positions farther than the rated range (500 m) from the anchors, are
  problems of ``check`` and errors of ``convert``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

from uwbswarm.cli.common import add_format_option, bar_size, show_progress

if TYPE_CHECKING:  # the readers are imported when a subcommand runs, so that --help starts at once
    from uwbswarm.io.zhang.dataset import ZhangDataset

__all__ = ["register", "summarise"]


@contextmanager
def _bar(args: argparse.Namespace, desc: str) -> Iterator[Callable[[int, int], None] | None]:
    """A tqdm bar on stderr fed by the reader's ``progress(done, total)`` (None when bars are off)."""
    if not show_progress(args):
        yield None
        return
    from tqdm import tqdm

    bar = tqdm(desc=desc, unit="file", file=sys.stderr, leave=False, **bar_size())

    def update(done: int, total: int) -> None:
        bar.total = total
        bar.n = done
        bar.refresh()

    try:
        yield update
    finally:
        bar.close()


def summarise(ds: ZhangDataset) -> dict[str, Any]:
    """A JSON-ready summary: environments, flights (points, channels, UAVs), static captures, problems."""
    envs = []
    for e, env in sorted(ds.environments.items()):
        flights = [
            {
                "name": f.name,
                "planned_points": None if f.planned_m is None else int(f.planned_m.shape[0]),
                "uavs": f.uavs,
                "measured_points": len(f.points),
                "channels": list(f.channels),
                "flight_level_channels": sorted(f.stacks),
            }
            for _, f in sorted(env.flights.items())
        ]
        envs.append(
            {
                "environment": e,
                "site": None if env.site is None else env.site.value,
                "anchors_m": env.anchors.positions.tolist(),
                "flights": flights,
            }
        )
    return {
        "root": str(ds.root),
        "files_read": ds.files_read,
        "environments": envs,
        "static_captures": len(ds.static),
        "static_frames": int(sum(len(c.offsets) for c in ds.static)),
        "problems": len(ds.problems),
    }


def _run_check(args: argparse.Namespace) -> int:
    from uwbswarm.io.zhang.reader import check_dataset

    start = time.perf_counter()
    with _bar(args, "checking") as progress:
        report = check_dataset(args.root, static=not args.no_static, progress=progress)
    elapsed = time.perf_counter() - start
    if args.format == "json":
        print(
            json.dumps(
                {
                    "root": str(report.root),
                    "files_read": report.files_read,
                    "seconds": round(elapsed, 3),
                    "problems": [
                        {"kind": p.kind.value, "path": p.path, "variable": p.variable, "message": p.message}
                        for p in report.problems
                    ],
                },
                indent=2,
            )
        )
    else:
        for p in report.problems:
            print(f"{p.kind.value}: {p.message}")
        flights = len(report.dataset.flights)
        print(
            f"{len(report.problems)} problem(s) in {report.files_read} files read "
            f"({flights} flights, {len(report.dataset.static)} static captures) in {elapsed:.2f} s"
        )
    return 0 if report.ok else 1


def _run_info(args: argparse.Namespace) -> int:
    from uwbswarm.io.zhang.reader import read_dataset

    with _bar(args, "reading") as progress:
        ds = read_dataset(args.root, static=not args.no_static, strict=False, progress=progress)
    info = summarise(ds)
    if args.format == "json":
        print(json.dumps(info, indent=2))
        return 0
    print(f"{info['root']}: {info['files_read']} files")
    for env in info["environments"]:
        print(f"Environment{env['environment']} ({env['site'] or 'unknown site'}), 8 anchors")
        for f in env["flights"]:
            chans = ",".join(str(c) for c in f["channels"]) or "none"
            print(
                f"  {f['name']}: {f['planned_points']} planned points, {f['uavs']} UAVs, "
                f"{f['measured_points']} measured points, channels {chans}"
            )
    print(f"static ranging: {info['static_captures']} captures, {info['static_frames']} frames")
    print(f"{info['problems']} problem(s); run 'uwbswarm dataset check' to list them")
    return 0


def _run_convert(args: argparse.Namespace) -> int:
    from uwbswarm.io.outputs import check_folder_output
    from uwbswarm.io.zhang.convert import convert_dataset
    from uwbswarm.io.zhang.reader import read_dataset

    check_folder_output(args.output)  # before any work: a bad -o fails at once
    with _bar(args, "reading") as progress:
        ds = read_dataset(args.root, static=not args.no_static, progress=progress)
    report = convert_dataset(ds, args.output, table_format=args.table_format, tum=not args.no_tum)
    if args.format == "json":
        print(
            json.dumps(
                {
                    "output": str(report.output),
                    "files": [str(f) for f in report.files],
                    "range_rows": report.range_rows,
                    "static_rows": report.static_rows,
                    "problems": [p.message for p in ds.problems],
                },
                indent=2,
            )
        )
    else:
        print(
            f"wrote {len(report.files)} files to {report.output} ({report.range_rows} range rows, "
            f"{report.static_rows} static rows)"
        )
        for p in ds.problems:
            print(f"warning: {p.message}", file=sys.stderr)
    return 0


def register(sub: Any) -> None:
    """Add the ``dataset`` subcommand and its ``check``, ``info`` and ``convert`` actions."""
    parser = sub.add_parser("dataset", help="check, summarise and convert the Zhang 2025 Data_set/ folder")
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)

    check = actions.add_parser("check", help="walk the whole tree and print every problem (exit 1 if any)")
    check.add_argument("root", help="the Data_set/ folder")
    check.add_argument("--no-static", action="store_true", help="skip the static ranging captures")
    add_format_option(check)
    check.set_defaults(func=_run_check)

    info = actions.add_parser("info", help="what the folder holds")
    info.add_argument("root", help="the Data_set/ folder")
    info.add_argument("--no-static", action="store_true", help="skip the static ranging captures")
    add_format_option(info)
    info.set_defaults(func=_run_info)

    conv = actions.add_parser(
        "convert", help="tidy CSV/Parquet tables and TUM trajectories, one folder per flight"
    )
    conv.add_argument("root", help="the Data_set/ folder")
    conv.add_argument("-o", "--output", required=True, help="output folder")
    conv.add_argument("--table-format", choices=("csv", "parquet"), default="csv", help="table file format")
    conv.add_argument("--no-static", action="store_true", help="leave out the static ranging-error table")
    conv.add_argument("--no-tum", action="store_true", help="leave out the TUM trajectory files")
    add_format_option(conv)
    conv.set_defaults(func=_run_convert)
