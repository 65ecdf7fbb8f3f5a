"""``uwbswarm solve``: estimates from a range table, by :func:`uwbswarm.pipeline.solve_ranges`.

The command parses, checks the outputs, reads the tables, calls the pipeline once, writes and prints: one
fix per epoch (snapshots), per time window (asynchronous ranges), the joint cluster solve (inter-node
ranges), or a track (``--track ekf|smoother|flight``). The output is the estimate table of
:mod:`uwbswarm.estimate` (CSV, Parquet, NDJSON or TUM by the suffix of ``-o``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from uwbswarm.cli.bag import add_bag_options
from uwbswarm.cli.common import add_format_option, check_positive, two_floats
from uwbswarm.errors import ConfigError, DatasetError
from uwbswarm.estimate import COMMON_BIAS_MEAN_M
from uwbswarm.pipeline.options import ChannelMode, SolveOptions, TrackMode
from uwbswarm.pipeline.pose import Body
from uwbswarm.solvers.methods import Method

if TYPE_CHECKING:  # the work's imports are inside the functions, so that ``solve --help`` starts at once
    import pandas as pd

    from uwbswarm.io.bags import BagTables
    from uwbswarm.pipeline import SolveRun

__all__ = ["options_from_args", "register", "solve_files"]


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``solve`` subcommand."""
    p = sub.add_parser(
        "solve",
        help="estimates from range tables: per epoch or time window, joint cluster, or tracked",
        description=(
            "Read anchors (anchor_id, x, y, z in m) and ranges (t and/or epoch, tag_id, anchor_id, range_m "
            "[, channel]) and write the estimate table: t|epoch, tag_id, [channel,] x, y, z, sigma_x, "
            "sigma_y, sigma_z, cov_xy, cov_xz, cov_yz, [vx, vy, vz,] n_ranges, status. Ranges at their own "
            "times are solved per time window, or range by range with --track."
        ),
    )
    p.add_argument(
        "--anchors", default=None, help="anchors table (.csv or .parquet); may be left out with a bag's --map"
    )
    p.add_argument(
        "--ranges",
        default=None,
        help="anchor-tag ranges (.csv or .parquet), or a ROS 1 / ROS 2 bag (.bag, a bag folder or its "
        "metadata.yaml): its links to nodes in the anchors table are anchor ranges, the rest tag-tag",
    )
    p.add_argument(
        "--inter-ranges",
        default=None,
        help="inter-node ranges (t|epoch, node_a, node_b, range_m): tag-tag ranges join the cluster; rows "
        "with one node in the anchors table are anchor ranges; --ranges may then be left out",
    )
    p.add_argument(
        "--biases",
        default=None,
        help="range offsets to remove (calibrate --biases-out: anchor_id, tag_id, [channel,] bias_m in m)",
    )
    p.add_argument("--method", default="auto", choices=[m.value for m in Method], help="default auto")
    p.add_argument(
        "--sigma",
        type=float,
        default=None,
        help="range standard deviation in m, stated (default: measured from the data; 0.1 m is the prior)",
    )
    p.add_argument("--2d", dest="two_d", action="store_true", help="known height: solve x, y only")
    p.add_argument(
        "--height",
        type=float,
        default=None,
        help="known height in m (with --2d; default the table's height column)",
    )
    p.add_argument("--channels", default="fuse", choices=[c.value for c in ChannelMode], help="default fuse")
    p.add_argument(
        "--track",
        default="none",
        choices=[t.value for t in TrackMode],
        help="none (per-epoch or windowed fixes, default), ekf (per-range EKF), smoother (EKF + RTS), "
        "flight (robust whole-flight smoother with link offsets, snapshots only)",
    )
    p.add_argument(
        "--rate", type=float, default=None, help="output rate in Hz (default: the link rate measured)"
    )
    p.add_argument("--window", type=float, default=None, help="output period in s (the same as 1 / --rate)")
    p.add_argument("--at", default=None, help="table of output times (column t, s)")
    p.add_argument(
        "--max-age", type=float, default=None, help="oldest range of a window in s (default 1.5 link periods)"
    )
    p.add_argument(
        "--q",
        type=float,
        default=None,
        help="tracker process noise, acceleration PSD m²/s³ (default: each tag's from its innovations)",
    )
    p.add_argument(
        "--max-gap",
        type=float,
        default=2.0,
        help="restart a track after this many s without a range (default 2)",
    )
    p.add_argument(
        "--max-range",
        type=float,
        default=None,
        help="longest plausible range in m; longer are counted, not used (default 500 + anchors' extent)",
    )
    p.add_argument(
        "--side",
        choices=("above", "below"),
        default=None,
        help="side of coplanar anchors' plane (their mirror)",
    )
    p.add_argument(
        "--x0", default=None, help="known start positions: table t (optional), tag_id, x, y, z [, sigma] (m)"
    )
    p.add_argument(
        "--pose", action="store_true", help="rigid-body poses of the tags' bodies (with --tag-offsets)"
    )
    p.add_argument(
        "--tag-offsets", default=None, help="body table: body_id (optional), tag_id, x, y, z (m, body frame)"
    )
    p.add_argument(
        "--pose-dof",
        type=int,
        choices=(4, 6),
        default=None,
        help="4 position + yaw, 6 full (default 6 with 3+ tags)",
    )
    p.add_argument(
        "--bias-sigma",
        type=two_floats,
        default=None,
        metavar="LINK[,COMMON]",
        help="prior standard deviations (m) of steady range biases per link and common to a tag's links, "
        "added to every covariance (default 0.1,0.25; 0 once calibrated)",
    )
    p.add_argument(
        "--tag-bias",
        type=float,
        default=None,
        metavar="M",
        help="a range bias common to each tag's links, m, removed instead of estimated (from tag-tag ranges "
        "too: radios alike; default: estimated "
        "per tag from the ranges where the anchors determine it; elsewhere the prior's mean, "
        f"{COMMON_BIAS_MEAN_M:+g} m, is taken off, or 0 once calibrated; 0 states calibrated radios)",
    )
    p.add_argument(
        "--bias-mean",
        type=float,
        default=None,
        metavar="M",
        help="prior mean (m) of the range bias common to a tag's links where the anchors do not determine "
        f"it (default {COMMON_BIAS_MEAN_M:+g}; with --biases 0, or the anchors' mean delay when the table "
        "holds the anchors' alone); its deviation is --bias-sigma's COMMON",
    )
    add_bag_options(p)
    p.add_argument(
        "-o",
        "--output",
        required=True,
        help="estimates to write: .csv, .parquet, .ndjson, .tum, .bag (ROS 1), .db3 or .mcap (a ROS 2 bag "
        "folder named without the suffix)",
    )
    p.add_argument("--tum", default=None, help="also write one TUM file per tag into this folder")
    p.add_argument(
        "--plot",
        default=None,
        metavar="OUT",
        help="a quick look without truth: top and side view per tag with the anchors, reported sigma "
        "against time (.png, .svg, .pdf or .html)",
    )
    add_format_option(p)
    p.set_defaults(func=_run)


def _read_x0(path: str) -> dict[str, np.ndarray]:  # type: ignore[type-arg]
    from uwbswarm.io.tables import read_table

    frame = read_table(path)
    missing = [c for c in ("tag_id", "x", "y", "z") if c not in frame.columns]
    if missing:
        raise DatasetError(
            f"{path}: missing column(s) {missing}; expected t (optional), tag_id, x, y, z [, sigma]"
        )
    if frame["tag_id"].duplicated().any():
        tag = frame["tag_id"][frame["tag_id"].duplicated()].iloc[0]
        raise DatasetError(f"{path}: tag_id {tag} has two start positions; give one per tag")
    pos = frame[["x", "y", "z"]].to_numpy(np.float64)
    if not np.isfinite(pos).all():
        raise DatasetError(
            f"{path}: a start position is not finite (row {int(np.flatnonzero(~np.isfinite(pos).all(1))[0])})"
        )
    out = {"tags": frame["tag_id"].to_numpy(np.int64), "x0": pos}
    if "t" in frame.columns:
        out["t"] = frame["t"].to_numpy(np.float64)
    if "sigma" in frame.columns:
        sig = frame["sigma"].to_numpy(np.float64)
        if not (np.isfinite(sig) & (sig > 0)).all():
            raise DatasetError(f"{path}: column 'sigma' must be positive metres")
        out["sigma"] = sig
    return out


def read_bodies(path: str) -> tuple[Body, ...]:
    """Rigid bodies from a table ``body_id`` (optional, default 1), ``tag_id``, ``x``, ``y``, ``z`` (m)."""
    from uwbswarm.io.tables import read_table

    frame = read_table(path)
    missing = [c for c in ("tag_id", "x", "y", "z") if c not in frame.columns]
    if missing:
        raise DatasetError(
            f"{path}: missing column(s) {missing}; expected body_id (optional), tag_id, x, y, z"
        )
    if "body_id" not in frame.columns:
        frame = frame.assign(body_id=1)
    if frame["tag_id"].duplicated().any():
        tag = frame["tag_id"][frame["tag_id"].duplicated()].iloc[0]
        raise DatasetError(f"{path}: tag_id {tag} appears twice; a tag sits on one body at one offset")
    offsets = frame[["x", "y", "z"]].to_numpy(np.float64)
    if not np.isfinite(offsets).all():
        raise DatasetError(f"{path}: an offset is not finite")
    bodies = []
    for body_id, part in frame.groupby("body_id", sort=True):
        try:
            bodies.append(
                Body(
                    int(body_id),
                    part["tag_id"].to_numpy(np.int64),
                    part[["x", "y", "z"]].to_numpy(np.float64),
                )
            )
        except ConfigError as err:
            raise DatasetError(f"{path}: {err}") from err
    return tuple(bodies)


def options_from_args(args: argparse.Namespace) -> SolveOptions:
    """The pipeline options of a parsed ``solve`` command line."""
    if args.pose and args.tag_offsets is None:
        raise ConfigError("--pose needs --tag-offsets body.csv (body_id, tag_id, x, y, z in the body frame)")
    if args.tag_offsets is not None and not args.pose:
        raise ConfigError("--tag-offsets is only used with --pose")
    if args.height is not None and not args.two_d:
        raise ConfigError("--height is only used with --2d")
    if args.rate is not None and args.window is not None:
        raise ConfigError("give --rate or --window, not both")
    rate = args.rate
    if args.window is not None:
        check_positive("--window", args.window, "s")  # inf was said as --rate 0.0
        rate = 1.0 / args.window
    at = None
    if args.at is not None:
        from uwbswarm.io.tables import read_table

        frame = read_table(args.at)
        if "t" not in frame.columns:
            raise DatasetError(f"{args.at}: no column 't' (output times in s); found {list(frame.columns)}")
        at = np.unique(frame["t"].to_numpy(np.float64))
    x0 = _read_x0(args.x0) if args.x0 is not None else {}
    biases = None
    if getattr(args, "biases", None) is not None:
        from uwbswarm.io.biases import read_biases

        biases = read_biases(args.biases)
    return SolveOptions(
        method=args.method,
        sigma=args.sigma,
        track=args.track,
        channels=args.channels,
        height=args.height,
        height_column=args.two_d and args.height is None,
        rate=rate,
        at=at,
        max_age=args.max_age,
        q=args.q,
        max_gap=args.max_gap,
        max_range=args.max_range,
        side=args.side,
        x0=x0.get("x0"),
        x0_tags=x0.get("tags"),
        x0_time=x0.get("t"),
        x0_sigma=x0.get("sigma"),
        bodies=read_bodies(args.tag_offsets) if args.pose else None,
        pose_dof=args.pose_dof,
        bias_sigma=args.bias_sigma,
        tag_bias=args.tag_bias,
        bias_mean=args.bias_mean,
        biases=biases,
    )


def solve_files(
    anchors: str | Path | None,
    ranges: str | Path | None,
    inter: str | Path | None,
    options: SolveOptions,
    *,
    bag: argparse.Namespace | None = None,
    timed_output: str | None = None,
) -> SolveRun:
    """Read the tables and run the pipeline (the library call behind the command).

    ``timed_output``: an output that needs times (a bag), refused before the solve when the ranges are
    keyed by epoch alone.

    ``ranges`` or ``inter`` may be a ROS bag (:func:`uwbswarm.io.bags.is_bag`), read with the bag options
    of ``bag`` (``--map``, ``--topic-pattern``, ``--time``): its Range links are inter-node ranges, so a link
    with one node in the anchors table is an anchor range of the other node; its nlink_parser anchor
    ranges are anchor ranges. Without ``anchors`` the anchors are the bag's static ones (its mapping).
    """
    # pandas and the estimators are imported once the first table is open (issue 17: ready to read in 0.5 s).
    from uwbswarm.cli.bag import read_bag_args
    from uwbswarm.io.bagfile import is_bag
    from uwbswarm.io.tables import InterRangeTable, RangeTable, read_anchors
    from uwbswarm.pipeline import solve_ranges

    bag_args = bag or argparse.Namespace()
    a = read_anchors(anchors) if anchors is not None else None
    r = None
    inter_parts: list[tuple[InterRangeTable, str]] = []
    for path, is_inter in ((ranges, False), (inter, True)):
        if path is None:
            continue
        if is_bag(path):
            tables = read_bag_args(bag_args, str(path))
            if tables.anchor_tracks is not None:
                return _solve_moving(tables, options, str(path), bag_args)
            if a is None and tables.anchors is not None:
                a = tables.anchors
            inter_parts.append((tables.inter, str(path)))
            if tables.ranges is not None:
                if r is not None:
                    raise ConfigError(f"{path}: anchor ranges come from two inputs; give one")
                r = tables.ranges
        elif is_inter:
            inter_parts.append((InterRangeTable.read(path), str(path)))
        else:
            r = RangeTable.read(path)
    if a is None:
        raise ConfigError("give --anchors anchors.csv, or a --map whose [anchors] place them")
    i = None
    inter_source = str(inter)
    if len(inter_parts) == 1:
        i, inter_source = inter_parts[0]
    elif inter_parts:
        import pandas as pd

        inter_source = " + ".join(src for _, src in inter_parts)
        i = InterRangeTable.from_frame(pd.concat([t.frame for t, _ in inter_parts]), source=inter_source)
    if i is not None and not len(i.frame):
        if r is None:
            raise DatasetError(f"{inter_source}: no ranges (the table holds no rows)")
        i = None
    if timed_output is not None and all("t" not in t.frame.columns for t in (r, i) if t is not None):
        raise ConfigError(
            f"{timed_output}: bags need times in seconds; the ranges are keyed by epoch alone (write a "
            "table, or give them a 't' column)"
        )
    return solve_ranges(
        a,
        r,
        i,
        options,
        source=str(ranges) if ranges is not None else "ranges",
        inter_source=inter_source,
        anchors_source=str(anchors or "the map"),
    )


def _solve_moving(
    tables: BagTables, options: SolveOptions, source: str, args: argparse.Namespace
) -> SolveRun:
    """A bag whose anchors move: on the mapping's platform, or each on its own pose source."""
    from uwbswarm.io.bagmap import read_bag_map
    from uwbswarm.pipeline import platform_from_tracks, solve_moving

    mapping = read_bag_map(args.map) if getattr(args, "map", None) else None
    assert tables.anchor_tracks is not None
    if tables.platform is not None and mapping is not None and mapping.platform is not None:
        platform, offsets = tables.platform, mapping.platform.offsets
        if tables.anchors is not None or set(tables.anchor_tracks["anchor_id"]) != set(offsets):
            raise ConfigError(f"{source}: give every anchor on the platform, or none moving; not a mix")
    else:
        if tables.anchors is not None:
            raise ConfigError(f"{source}: anchors {tables.anchors.ids.tolist()} are static and others move")
        platform, offsets = platform_from_tracks(tables.anchor_tracks)
    return solve_moving(tables.ranges, tables.inter, platform, offsets, options, source=source)


def _plot(args: argparse.Namespace, table: pd.DataFrame) -> Path:
    """``--plot``: the estimates alone, with the anchors (matplotlib is imported only here)."""
    from uwbswarm.analysis.run_plots import fig_estimates, save_plot
    from uwbswarm.io.tables import read_anchors

    # Anchors placed by a bag's mapping (no --anchors) are not drawn.
    anchors = read_anchors(args.anchors).positions if args.anchors is not None else np.zeros((0, 3))
    what = f"{len(table)} estimates of {args.ranges or args.inter_ranges} with the anchors of {args.anchors}"
    return save_plot(
        fig_estimates(table, anchors, title=f"uwbswarm solve: {args.output}"),
        args.plot,
        title=f"uwbswarm solve: {args.output}",
        caption=f"Data: {what} (track {args.track}). Left: top view per tag, anchors as triangles; middle: "
        "side view; right: the reported horizontal sigma against time.",
    )


def _run(args: argparse.Namespace) -> int:
    from uwbswarm.io.estimates import check_output, write_estimates, write_tum_folder

    if args.ranges is None and args.inter_ranges is None:
        raise ConfigError("give --ranges, --inter-ranges, or both")
    # Before any work: a bad -o fails at once, and no input or recording is ever written over.
    inputs = [args.ranges, args.inter_ranges, args.anchors, args.biases, args.at, args.x0, args.tag_offsets]
    check_output(args.output, inputs=[*inputs, getattr(args, "map", None)])
    if args.tum is not None:
        from uwbswarm.io.outputs import check_folder_output

        check_folder_output(args.tum)
    if args.plot is not None:
        from uwbswarm.analysis.run_plots import check_plot_path

        check_plot_path(args.plot)
    options = options_from_args(args)
    is_bag_out = Path(args.output).suffix.lower() in (".bag", ".db3", ".mcap")
    run = solve_files(
        args.anchors,
        args.ranges,
        args.inter_ranges,
        options,
        bag=args,
        timed_output=str(args.output) if is_bag_out else None,
    )
    table = run.to_frame()
    paths = write_estimates(table, args.output)
    plotted = _plot(args, table) if args.plot is not None else None
    if args.tum is not None:
        paths += write_tum_folder(table, args.tum)
    counts = run.status_counts()
    summary = {
        "output": [str(p) for p in paths],
        "estimates": len(table),
        "method": run.method,
        "asynchronous": run.asynchronous,
        "status": counts,
        "inputs": run.counts,
        "notes": run.notes,
    }
    if plotted is not None:
        summary["plot"] = str(plotted)
    import numpy as np

    notes = list(run.notes)
    positioned = int(np.isfinite(table[["x", "y", "z"]].to_numpy(float)).all(axis=1).sum())
    if Path(args.output).suffix.lower() in (".bag", ".db3", ".mcap", ".tum") and positioned < len(table):
        # Pose messages and TUM lines need a position: the rows without one are not in the file.
        summary["written"] = positioned
        notes.append(f"{len(table) - positioned} rows without a position are not in the file")
        summary["notes"] = notes
    if args.format == "json":
        print(json.dumps(summary, indent=2))
    else:
        status = ", ".join(f"{k} {v}" for k, v in counts.items())
        where = str(paths[0]) if len(paths) == 1 else f"{paths[0]} (+{len(paths) - 1} files)"
        noun = "estimate" if len(table) == 1 else "estimates"
        print(f"wrote {len(table)} {noun} ({run.method}) to {where}: {status}")
        for name, n in run.counts.items():
            print(f"  {name}: {n}")
        for note in notes:
            print(f"  {note}")
        if plotted is not None:
            print(f"plot: {plotted}")
    return 0
