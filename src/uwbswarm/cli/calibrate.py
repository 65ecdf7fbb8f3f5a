"""``uwbswarm calibrate``: anchor positions and range offsets from the data (:mod:`uwbswarm.calibration`).

Three inputs, three calibrations::

    uwbswarm calibrate --inter-ranges inter.csv [--dim 2|3] -o anchors.csv [--biases-out biases.csv]
    uwbswarm calibrate --anchors surveyed.csv --ranges flight.csv [--prior-sigma S] -o anchors.csv \\
                       --biases-out biases.csv
    uwbswarm calibrate --static static.csv --biases-out biases.csv

The first surveys a static network from its inter-node ranges (a bag works too); ``--anchors`` then names
surveyed points to align the result to. The second adjusts the surveyed anchors and the delays jointly
with the tags' places over a flight. The third takes offsets from ranges at known distances. The anchors
table gets sigma columns (and the covariances); the bias table is the one ``uwbswarm solve --biases`` and
``uwbswarm live --biases`` apply.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from uwbswarm.cli.common import add_format_option
from uwbswarm.errors import ConfigError, DatasetError

__all__ = ["register"]


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``calibrate`` subcommand."""
    p = sub.add_parser(
        "calibrate",
        help="anchor positions and range offsets from inter-node ranges, a flight or a static test",
        description=(
            "--inter-ranges: positions of a static network's nodes (anchor_id = node id) up to a gauge, with "
            "node delays; --anchors + --ranges: surveyed anchors and delays adjusted jointly with the tags' "
            "places over a flight; --static: offsets from ranges at known distances. Writes the anchors "
            "table with sigma columns (-o) and the bias table (--biases-out)."
        ),
    )
    p.add_argument(
        "--inter-ranges", default=None, help="inter-node ranges t|epoch, node_a, node_b, range_m (or a bag)"
    )
    p.add_argument(
        "--anchors", default=None, help="surveyed anchors (flight prior; with --inter-ranges: alignment)"
    )
    p.add_argument(
        "--ranges",
        default=None,
        help="flight ranges t|epoch, tag_id, anchor_id, range_m [, channel] (or a bag)",
    )
    p.add_argument(
        "--static", default=None, help="static test: range_m, true_m [, tag_id, anchor_id, channel, los]"
    )
    p.add_argument(
        "--dim", type=int, choices=(2, 3), default=None, help="layout dimension (default: from the data)"
    )
    p.add_argument(
        "--gauge",
        default=None,
        metavar="A,B,C",
        help="node ids: A at the origin, B on +x, C in the xy-plane (default: the first good triangle)",
    )
    p.add_argument(
        "--delays",
        default="auto",
        choices=("auto", "node", "common", "none"),
        help="network delays: per node, one common, none, or auto (per node when the links demand it)",
    )
    p.add_argument(
        "--prior-sigma",
        type=float,
        default=None,
        help="flight: prior sigma of each surveyed coordinate in m (default 0.5)",
    )
    p.add_argument(
        "--anchor-axes",
        default="xyz",
        help="flight: anchor coordinates that may move (xyz, z, or '' for none)",
    )
    p.add_argument("--no-delays", action="store_true", help="flight: do not estimate delays")
    p.add_argument(
        "--share-channels",
        action="store_true",
        help="flight: the channels of one epoch and tag were measured at one place",
    )
    p.add_argument("--knot-period", type=float, default=None, help="flight with times: place length in s")
    p.add_argument("-o", "--output", default=None, help="anchors table to write (.csv or .parquet)")
    p.add_argument("--biases-out", default=None, help="bias table to write (.csv or .parquet)")
    add_format_option(p)
    p.set_defaults(func=_run)


def _gauge(text: str | None) -> tuple[int, int, int] | None:
    if text is None:
        return None
    try:
        a, b, c = (int(v) for v in text.split(","))
    except ValueError as err:
        raise ConfigError(f"--gauge {text!r}: expected three node ids A,B,C") from err
    return a, b, c


def _check_outputs(args: argparse.Namespace, anchors_out: bool) -> None:
    """Before any work: every output can be written (a calibration takes seconds, and a bad second output
    found after it would leave the first written)."""
    from uwbswarm.io.estimates import check_output

    for flag, path in (("-o", args.output), ("--biases-out", args.biases_out)):
        if path is None:
            continue
        if Path(path).suffix.lower() not in (".csv", ".parquet"):
            raise ConfigError(f"{flag} {path}: unknown table format; expected .csv or .parquet")
        try:
            check_output(
                path, (".csv", ".parquet"), [args.inter_ranges, args.anchors, args.ranges, args.static]
            )
        except ConfigError as err:
            raise ConfigError(f"{flag} {err}") from err
    if args.output is not None and args.biases_out is not None:
        if Path(args.output).resolve() == Path(args.biases_out).resolve():
            raise ConfigError(f"-o and --biases-out name the same file {args.output}")
    if anchors_out and args.output is None and args.biases_out is None:
        raise ConfigError("nothing to write: give -o anchors.csv and/or --biases-out biases.csv")
    if not anchors_out and args.biases_out is None:
        raise ConfigError("--static writes only offsets: give --biases-out biases.csv")


def _run(args: argparse.Namespace) -> int:
    modes = [
        m for m, on in (("inter", args.inter_ranges), ("flight", args.ranges), ("static", args.static)) if on
    ]
    if len(modes) != 1:
        raise ConfigError("give exactly one of --inter-ranges, --ranges (with --anchors) or --static")
    mode = modes[0]
    _check_outputs(args, mode != "static")
    summary: dict[str, Any] = {"mode": mode}
    if mode == "inter":
        summary |= _network(args)
    elif mode == "flight":
        summary |= _flight(args)
    else:
        summary |= _static(args)
    if args.format == "json":
        print(json.dumps(summary, indent=2))
    else:
        print(summary.pop("headline"))
        for key, value in summary.items():
            if key in ("mode", "notes", "output"):
                continue
            print(f"  {key}: {value}")
        for note in summary.get("notes", []):
            print(f"  {note}")
    return 0


def _write(args: argparse.Namespace, anchors: Any, biases: Any) -> list[str]:
    from uwbswarm.io.tables import write_table

    paths = []
    if args.output is not None and anchors is not None:
        paths.append(str(write_table(anchors, args.output)))
    if args.biases_out is not None:
        paths.append(str(biases.write(args.biases_out)))
    return paths


def _network(args: argparse.Namespace) -> dict[str, Any]:
    import numpy as np

    from uwbswarm.calibration import calibrate_anchors
    from uwbswarm.io.bags import is_bag, read_bag
    from uwbswarm.io.tables import InterRangeTable, read_anchors
    from uwbswarm.pipeline.solve import unit_mismatch

    if args.prior_sigma is not None or args.no_delays or args.share_channels or args.knot_period is not None:
        raise ConfigError("--prior-sigma, --no-delays, --share-channels and --knot-period are flight options")
    path = args.inter_ranges
    inter = read_bag(path).inter if is_bag(path) else InterRangeTable.read(path)
    surveyed = read_anchors(args.anchors) if args.anchors is not None else None
    # Before the solve, as for a flight: a survey in other units than the ranges is an error, said at once.
    units = (
        unit_mismatch(inter.frame["range_m"].to_numpy(np.float64), surveyed.positions, str(args.anchors))
        if surveyed is not None
        else []
    )
    cal = calibrate_anchors(
        inter, dim=args.dim, gauge=_gauge(args.gauge), surveyed=surveyed, delays=args.delays, source=str(path)
    )
    frame = cal.anchors_frame()
    paths = _write(args, frame, cal.biases())

    def pairs(sel: Any) -> list[str]:
        return [f"{cal.ids[i]}-{cal.ids[j]}" for i, j in zip(cal.link_a[sel], cal.link_b[sel], strict=True)]

    cut = (
        np.isfinite(cal.link_cut) if len(cal.link_cut) == len(cal.link_a) else np.zeros(len(cal.link_a), bool)
    )
    moving = cal.moving if len(cal.moving) == len(cal.ids) else np.zeros(len(cal.ids), bool)
    return {
        "headline": (
            f"calibrated {len(frame)} of {len(cal.ids)} nodes in {cal.dim}-D from {len(cal.link_a)} links "
            f"(RMS residual {cal.rms_m:.3f} m, link scatter {cal.tau:.3f} m; "
            f"{int(cal.rejected.sum())} links rejected, {int(moving.sum())} moving "
            f"node{'' if int(moving.sum()) == 1 else 's'})" + (f"; wrote {', '.join(paths)}" if paths else "")
        ),
        "output": paths,
        "dim": cal.dim,
        "gauge": list(cal.gauge),
        "rms_m": round(cal.rms_m, 4),
        "rejected links": pairs(cal.rejected),
        "moving nodes": [int(i) for i in cal.ids[moving]],
        "links cut at the motion": pairs(cut),
        "ranges not usable (not finite, <= 0 or too long)": cal.ranges_left_out,
        "not determined": [int(i) for i in cal.ids[~cal.determined]],
        "flip-ambiguous": [int(i) for i in cal.ids[cal.flip_ambiguous]],
        "notes": units + cal.notes,
    }


def _flight(args: argparse.Namespace) -> dict[str, Any]:
    import numpy as np

    from uwbswarm.calibration import DEFAULT_PRIOR_SIGMA_M, calibrate_flight
    from uwbswarm.io.bags import is_bag, read_bag
    from uwbswarm.io.tables import RangeTable, read_anchors
    from uwbswarm.pipeline.solve import unit_mismatch

    if args.anchors is None:
        raise ConfigError("--ranges calibrates a flight: give the surveyed --anchors too")
    if args.dim is not None or args.gauge is not None or args.delays != "auto":
        raise ConfigError("--dim, --gauge and --delays are options of --inter-ranges")
    anchors = read_anchors(args.anchors)
    as_tags = ""
    if is_bag(args.ranges):
        from uwbswarm.pipeline.inputs import split_inter

        inter = read_bag(args.ranges).inter
        extra, _, _ = split_inter(inter.frame, anchors.ids)
        ranges = RangeTable.from_frame(extra, source=str(args.ranges))
        nodes = np.union1d(inter.frame["node_a"].to_numpy(), inter.frame["node_b"].to_numpy())
        tags = np.setdiff1d(nodes, anchors.ids)
        as_tags = f" (the bag's nodes {tags.tolist()} are taken as tags: they are not in {args.anchors})"
    else:
        ranges = RangeTable.read(args.ranges)
    # Before the solve: anchors in other units than the ranges are an error, said at once.
    units = unit_mismatch(ranges.frame["range_m"].to_numpy(np.float64), anchors.positions, str(args.anchors))
    try:
        cal = calibrate_flight(
            anchors,
            ranges,
            prior_sigma=DEFAULT_PRIOR_SIGMA_M if args.prior_sigma is None else args.prior_sigma,
            share_channels=args.share_channels,
            knot_period=args.knot_period,
            anchor_axes=args.anchor_axes,
            delays=not args.no_delays,
            source=str(args.ranges),
        )
    except DatasetError as err:
        raise DatasetError(f"{err}{as_tags}") from err
    paths = _write(args, cal.anchors_frame(), cal.biases())
    return {
        "headline": (
            f"adjusted {int(cal.anchor_determined.any(axis=1).sum())} of {len(cal.anchor_ids)} anchors and "
            f"{int(cal.delay_determined.sum())} of {cal.delay_determined.size} delays (the others kept at "
            f"their priors) over "
            f"{cal.n_places} places ({cal.n_ranges} ranges, noise {cal.sigma:.3f} m)"
            + (f"; wrote {', '.join(paths)}" if paths else "")
        ),
        "output": paths,
        "sigma_m": round(cal.sigma, 4),
        "rms_m": round(cal.rms_m, 4),
        "notes": units
        + cal.notes
        + (
            [
                "the flight determined nothing: the anchors table is the survey, and the bias table's rows "
                "are marked not determined, so solve and live keep their own priors for these radios (as "
                "without the tables)"
            ]
            if not (cal.anchor_determined.any() or cal.delay_determined.any())
            else []
        ),
    }


def _static(args: argparse.Namespace) -> dict[str, Any]:
    from uwbswarm.calibration import calibrate_static
    from uwbswarm.io.tables import read_table

    if args.output is not None:
        raise ConfigError("--static writes only offsets (--biases-out); -o is for anchors")
    others = [
        name
        for name, given in (
            ("--dim", args.dim is not None),
            ("--gauge", args.gauge is not None),
            ("--delays", args.delays != "auto"),
            ("--prior-sigma", args.prior_sigma is not None),
            ("--anchor-axes", args.anchor_axes != "xyz"),
            ("--no-delays", args.no_delays),
            ("--share-channels", args.share_channels),
            ("--knot-period", args.knot_period is not None),
        )
        if given
    ]
    if others:
        raise ConfigError(
            f"{', '.join(others)}: options of a network (--inter-ranges) or flight (--ranges) calibration; a "
            "static test (--static) takes none"
        )
    cal = calibrate_static(read_table(args.static), source=str(args.static))
    paths = _write(args, None, cal.biases)
    return {
        "headline": (
            f"{len(cal.biases.bias)} offsets from {cal.n_ranges} ranges at known distances (RMS residual "
            f"{cal.rms_m:.3f} m); wrote {', '.join(paths)}"
        ),
        "output": paths,
        "offsets_m": [round(float(v), 4) for v in cal.biases.bias],
        "notes": cal.notes,
    }
