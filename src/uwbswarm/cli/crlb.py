"""``uwbswarm crlb``: Cramer-Rao bounds and DOP of an anchor layout at given points."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING

import numpy as np

from uwbswarm.cli.common import add_format_option, check_positive
from uwbswarm.errors import DatasetError
from uwbswarm.estimate import DEFAULT_SIGMA_M

if TYPE_CHECKING:  # the work's imports are inside the functions, so that --help starts at once
    import pandas as pd

__all__ = ["bounds_frame", "register"]


def bounds_frame(anchors_path: str, points_path: str, sigma: float, known_height: bool) -> pd.DataFrame:
    """The points table with rmse_bound, peb, sigma_x/y/z, gdop, pdop, hdop, vdop and condition added."""

    from uwbswarm.geometry import crlb, dop
    from uwbswarm.io.tables import MAX_COORDINATE_M, read_anchors, read_table

    anchors = read_anchors(anchors_path)
    points = read_table(points_path)
    missing = [c for c in "xyz" if c not in points.columns]
    if missing:
        raise DatasetError(f"{points_path}: missing column(s) {missing}; expected x, y, z (m)")
    try:
        xyz = points[["x", "y", "z"]].to_numpy(np.float64)
    except ValueError as err:
        raise DatasetError(f"{points_path}: x, y, z must be numbers (m): {err}") from err
    bad = ~(np.isfinite(xyz) & (np.abs(xyz) <= MAX_COORDINATE_M)).all(axis=1)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise DatasetError(
            f"{points_path}: row {row} has point {xyz[row].tolist()} m; x, y, z must be finite metres within "
            f"{MAX_COORDINATE_M:.0e} m of the origin"
        )
    bound = crlb(anchors.positions, xyz, sigma, known_height=known_height)
    geo = dop(anchors.positions, xyz)
    out = points.copy()
    out["rmse_bound"] = bound.rmse_bound
    out["peb"] = bound.peb
    for i, axis in enumerate("xyz"):
        out[f"sigma_{axis}"] = bound.axis_std[:, i]
    out["gdop"], out["pdop"], out["hdop"], out["vdop"] = geo.gdop, geo.pdop, geo.hdop, geo.vdop
    out["condition"] = bound.condition
    return out


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``crlb`` subcommand."""
    p = sub.add_parser(
        "crlb",
        help="CRLB and DOP of an anchor layout",
        description=(
            "For every point (columns x, y, z in m; other columns are kept) print or write the per-axis RMSE "
            "bound sqrt(trace/3), the position error bound, per-axis sigmas, DOP and the condition number."
        ),
    )
    p.add_argument("--anchors", required=True, help="anchors table (.csv or .parquet)")
    p.add_argument("--points", required=True, help="points table with x, y, z (.csv or .parquet)")
    p.add_argument(
        "--sigma",
        type=float,
        default=DEFAULT_SIGMA_M,
        help=f"range standard deviation in m (default {DEFAULT_SIGMA_M})",
    )
    p.add_argument("--2d", dest="two_d", action="store_true", help="known height: bound x, y only")
    p.add_argument("-o", "--output", help="write the table here (.csv or .parquet) instead of printing")
    add_format_option(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from uwbswarm.io.estimates import check_output
    from uwbswarm.io.tables import write_table

    check_positive("--sigma", args.sigma, "m")
    if args.output:
        check_output(args.output, (".csv", ".parquet"))  # before any work: a bad -o fails at once
    table = bounds_frame(args.anchors, args.points, args.sigma, args.two_d)
    if args.output:
        path = write_table(table, args.output)
        if args.format == "json":
            print(json.dumps({"output": str(path), "points": len(table)}))
        else:
            print(f"wrote bounds for {len(table)} points to {path}")
    elif args.format == "json":
        print(table.to_json(orient="records"))
    else:
        print(table.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    return 0
