"""``uwbswarm simulate``: synthetic datasets and experiments.

- ``uwbswarm simulate zhang2025 -o Data_set/ [--seed S] [--quick]``: a complete synthetic Zhang 2025 dataset
  in the authors' layout (passes ``uwbswarm dataset check``), plus ``Synthetic_truth/`` (true positions and
  measured UAV-UAV ranges);
- ``uwbswarm simulate tiers -o DIR [--seed S] [--quick]``: the TIERS (Xianjia et al. 2021) experiments as
  range tables plus truth, with ``summary.csv`` and the field comparison in ``field/``;
- ``uwbswarm simulate sweep -o results.csv [--scheduler tcp://HOST:PORT] ...``: a Monte Carlo sweep on Dask.

Every ``-o`` is checked before any work; a tree is written into a temporary folder renamed into place at
the end, and a table to a temporary file renamed at the end, so that a failed run leaves no half output.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from uwbswarm.cli.common import add_format_option, check_positive

__all__ = ["register"]


def _print(args: argparse.Namespace, summary: dict[str, Any], lines: list[str]) -> None:
    if args.format == "json":
        print(json.dumps(summary, indent=2))
    else:
        print("\n".join(lines))


def _run_zhang(args: argparse.Namespace) -> int:
    check_positive("--seed", args.seed, "", least=0)  # numpy refuses a negative seed
    from uwbswarm.io.outputs import check_folder_output
    from uwbswarm.sim.zhang_synth import simulate_zhang_campaign, write_synthetic_dataset

    check_folder_output(args.output)  # before any work: a bad -o fails at once
    t0 = time.perf_counter()
    campaign = simulate_zhang_campaign(args.seed, quick=args.quick)
    out = write_synthetic_dataset(args.output, campaign)
    flights = []
    for sf in campaign.flights:
        errs = np.concatenate(
            [np.sqrt(np.sum((sf.fixes_m[c] - sf.truth_m[c]) ** 2, axis=-1) / 3).ravel() for c in sf.fixes_m]
        )
        flights.append(
            {
                "flight": sf.flight.folder,
                "environment": sf.flight.environment.value,
                "median_fix_error_m": float(np.nanmedian(errs)),
            }
        )
    summary = {
        "root": str(out.root),
        "files": len(out.files),
        "static_captures": len(campaign.static),
        "seed": args.seed,
        "seconds": round(time.perf_counter() - t0, 2),
        "flights": flights,
    }
    lines = [
        f"wrote {len(out.files)} files to {out.root} in {summary['seconds']} s "
        f"({len(campaign.static)} static captures)"
    ]
    lines += [
        f"  {f['flight']:18} {f['environment']:8} median fix error (rms per axis) "
        f"{f['median_fix_error_m']:.3f} m"
        for f in flights
    ]
    _print(args, summary, lines)
    return 0


def _run_tiers(args: argparse.Namespace) -> int:
    check_positive("--seed", args.seed, "", least=0)  # numpy refuses a negative seed
    from uwbswarm.io.outputs import check_folder_output
    from uwbswarm.sim.tiers_campaign import simulate_tiers, write_tiers

    check_folder_output(args.output)  # before any work: a bad -o fails at once
    t0 = time.perf_counter()
    kwargs: dict[str, Any] = {}
    if args.separations:
        kwargs["separations_m"] = args.separations
    if args.flights:
        kwargs["flights"] = args.flights
    campaign = simulate_tiers(args.seed, quick=args.quick, field=not args.no_field, **kwargs)
    files = write_tiers(args.output, campaign)
    table = campaign.summary()
    summary = {
        "root": str(args.output),
        "files": len(files),
        "experiments": len(campaign.experiments),
        "seconds": round(time.perf_counter() - t0, 2),
        "summary": table.to_dict(orient="records"),
    }
    if campaign.field is not None:
        summary["field"] = campaign.field.summary().to_dict(orient="records")
    lines = [
        f"wrote {len(files)} files for {len(campaign.experiments)} flights to {args.output} "
        f"in {summary['seconds']} s",
        "median errors (m):",
    ]
    piv = table.pivot_table(
        index=["flight", "separation_m"], columns=["feedback", "metric", "axis"], values="median_m"
    )
    lines.append(piv.to_string(float_format=lambda v: f"{v:.3f}"))
    if campaign.field is not None:
        lines.append("field flight (errors vs truth, m):")
        fs = campaign.field.summary()
        lines.append(fs[fs["reference"] == "truth"].to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    _print(args, summary, lines)
    return 0


def _run_sweep(args: argparse.Namespace) -> int:
    check_positive("--seed", args.seed, "", least=0)  # numpy refuses a negative seed
    from uwbswarm.io.estimates import check_output
    from uwbswarm.io.tables import write_table
    from uwbswarm.sim.sweep import run_sweep, sweep_tasks

    if args.output:
        check_output(args.output, (".csv", ".parquet"))  # before the sweep runs, not after
    tasks = sweep_tasks(args.scenes, args.noises, args.flights, args.estimators, args.replicates, args.seed)
    t0 = time.perf_counter()
    table = run_sweep(tasks, scheduler=args.scheduler)
    seconds = round(time.perf_counter() - t0, 2)
    if args.output:
        write_table(table, args.output)
    agg = (
        table.groupby(["scene", "noise", "flight", "estimator"], sort=True)[["median_3d_m", "rms_axis_m"]]
        .mean()
        .reset_index()
    )
    summary = {
        "tasks": len(tasks),
        "scheduler": args.scheduler,
        "seconds": seconds,
        "output": args.output,
        "results": agg.to_dict(orient="records"),
    }
    lines = [
        f"{len(tasks)} tasks on {args.scheduler} in {seconds} s"
        + (f"; wrote {args.output}" if args.output else ""),
        agg.to_string(index=False, float_format=lambda v: f"{v:.3f}"),
    ]
    _print(args, summary, lines)
    return 0


def register(sub: Any) -> None:
    """Add ``simulate`` with its ``zhang2025``, ``tiers`` and ``sweep`` subcommands."""
    parser = sub.add_parser("simulate", help="synthetic datasets, TIERS experiments, Monte Carlo sweeps")
    inner = parser.add_subparsers(dest="simulate_command", metavar="WHAT", required=True)

    z = inner.add_parser("zhang2025", help="a synthetic Zhang 2025 Data_set/ in the authors' layout")
    z.add_argument("-o", "--output", required=True, type=Path, help="the Data_set/ folder to create")
    z.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    z.add_argument("--quick", action="store_true", help="1 short capture per static-test folder")
    add_format_option(z)
    z.set_defaults(func=_run_zhang)

    t = inner.add_parser("tiers", help="the TIERS UAV-UGV experiments as range tables plus truth")
    t.add_argument("-o", "--output", required=True, type=Path, help="output folder")
    t.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    t.add_argument("--quick", action="store_true", help="two flights, faster cruise, UWB feedback only")
    t.add_argument("--separations", nargs="+", type=float, help="anchor separations, m (default all six)")
    t.add_argument("--flights", nargs="+", help="vertical, square5, square10, square20 (default all)")
    t.add_argument("--no-field", action="store_true", help="skip the field experiment (GNSS, VIO, lidar)")
    add_format_option(t)
    t.set_defaults(func=_run_tiers)

    s = inner.add_parser("sweep", help="Monte Carlo sweep over scene x noise x flight x estimator on Dask")
    s.add_argument("-o", "--output", help="results table (.csv or .parquet)")
    s.add_argument("--scenes", nargs="+", default=["zhang-outdoor", "zhang-indoor"], help="e.g. tiers-1.2")
    s.add_argument("--noises", nargs="+", default=["gaussian-0.1", "zhang-flight"], help="noise models")
    s.add_argument(
        "--flights",
        nargs="+",
        default=["v", "grid"],
        help="Zhang plans (straight, climb, circle, disperse), hover, or <generator>-<K> with generator "
        "line, v, grid, climb, ring or dispersal for K UAVs (e.g. ring-12); default v grid",
    )
    s.add_argument("--estimators", nargs="+", default=["anchor-ref", "gn"], help="solver methods")
    s.add_argument("--replicates", type=int, default=4, help="Monte Carlo runs per cell (default 4)")
    s.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    s.add_argument(
        "--scheduler",
        default="local",
        help="serial, local (Dask threads, default), processes or tcp://HOST:PORT",
    )
    add_format_option(s)
    s.set_defaults(func=_run_sweep)
