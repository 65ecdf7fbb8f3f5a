"""``uwbswarm solve``: per-epoch fixes from tidy anchor and range tables.

Structured in three steps:

1. :func:`build_inputs` reads ``anchors.csv`` and ``ranges.csv`` (and ``--inter-ranges``) into dense arrays
   (one block per channel, or all channels fused into one block whose anchors are repeated per channel);
2. :func:`estimate_blocks` runs, on every block, the batched per-epoch solver, the joint cluster solver
   (when inter-UAV ranges are given), or a tracker (``--track ekf|smoother``);
3. :func:`fixes_frame` turns the estimates into the output table
   ``epoch|t, tag_id, [channel,] x, y, z, sigma_x, sigma_y, sigma_z, n_ranges, status`` plus
   ``vx, vy, vz`` for tracked output.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from uwbswarm.choice import Choice
from uwbswarm.cli.common import add_format_option, progress
from uwbswarm.errors import ConfigError, DatasetError
from uwbswarm.solvers.methods import Method

if TYPE_CHECKING:  # the work's imports are inside the functions, so that ``solve --help`` starts at once
    import pandas as pd

    from uwbswarm.io.tables import Anchors
    from uwbswarm.solvers import FixResult

__all__ = [
    "ChannelMode",
    "Estimate",
    "RangeBlock",
    "SolveInputs",
    "TrackMode",
    "build_inputs",
    "estimate_blocks",
    "fixes_frame",
    "register",
]


class ChannelMode(Choice):
    """How several channels per epoch are used: ``fuse`` into one fix, or one fix per ``each`` channel."""

    __label__ = "channel mode"

    FUSE = "fuse"
    EACH = "each"


class TrackMode(Choice):
    """``none``: one fix per epoch; ``ekf``: constant-velocity EKF with per-range updates; ``smoother``: the
    robust batch smoother over the whole sequence (:func:`uwbswarm.tracking.track_flight`)."""

    __label__ = "track mode"

    NONE = "none"
    EKF = "ekf"
    SMOOTHER = "smoother"


@dataclass(frozen=True, slots=True)
class RangeBlock:
    """Dense ranges for one solve.

    Attributes
    ----------
    channel : int or None
        The channel of an ``each`` block; None for a fused block or a table without channels.
    anchors : (M', 3) float64, m
        Anchor positions of the last range axis (repeated per channel when fused).
    ranges : (N, K, M') float64, m
    """

    channel: int | None
    anchors: npt.NDArray[np.float64]
    ranges: npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Estimate:
    """What any estimator of this command returns, on the (N, K) epoch x tag grid.

    Attributes
    ----------
    positions : (N, K, 3) float64, m
    covariance : (N, K, 3, 3) float64, m^2
    n_ranges : (N, K) int64
        Ranges the estimate used at that epoch.
    status : (N, K) str
        Status names (:class:`~uwbswarm.solvers.FixStatus`, :class:`~uwbswarm.coop.ClusterStatus`, or
        ``OK``/``NO_ESTIMATE`` for tracks).
    velocities : (N, K, 3) float64, m per time unit, or None
    """

    positions: npt.NDArray[np.float64]
    covariance: npt.NDArray[np.float64]
    n_ranges: npt.NDArray[np.int64]
    status: npt.NDArray[np.str_]
    velocities: npt.NDArray[np.float64] | None = None

    @classmethod
    def from_fix(cls, res: FixResult) -> Estimate:
        from uwbswarm.solvers import FixStatus

        names = np.array([st.name for st in FixStatus])
        return cls(res.positions, res.covariance, res.n_used.astype(np.int64), names[res.status])

    @property
    def sigma(self) -> npt.NDArray[np.float64]:
        """(N, K, 3) per-axis standard deviations (m)."""
        diag = np.diagonal(self.covariance, axis1=-2, axis2=-1)
        return np.sqrt(np.clip(diag, 0.0, None))


@dataclass(frozen=True, slots=True)
class SolveInputs:
    """Everything a solve needs, read from the tables.

    Attributes
    ----------
    anchors : Anchors
    time_name : str
        ``"epoch"`` or ``"t"``.
    times : (N,) epochs or seconds
    tag_ids : (K,) int64
    blocks : list of RangeBlock
    inter : (N, K, K) float64, m, or None
        Measured inter-tag ranges (``--inter-ranges``), NaN where missing.
    """

    anchors: Anchors
    time_name: str
    times: npt.NDArray[np.generic]
    tag_ids: npt.NDArray[np.int64]
    blocks: list[RangeBlock]
    inter: npt.NDArray[np.float64] | None = None


def build_inputs(
    anchors_path: str | Path,
    ranges_path: str | Path,
    channels: ChannelMode | str,
    inter_path: str | Path | None = None,
) -> SolveInputs:
    """Read the tables and build the range blocks (all on a common time and tag axis)."""
    from uwbswarm.io.tables import InterRangeTable, RangeTable, read_anchors, time_column

    mode = ChannelMode.parse(channels)
    anchors = read_anchors(anchors_path)
    table = RangeTable.read(ranges_path)
    chans: list[int | None] = list(table.channels) or [None]
    frame = table.frame
    unknown = np.setdiff1d(frame["anchor_id"].to_numpy(np.int64), anchors.ids)
    if len(unknown):
        rows = int(np.isin(frame["anchor_id"].to_numpy(np.int64), unknown).sum())
        raise DatasetError(
            f"{ranges_path}: anchor_id {', '.join(map(str, unknown.tolist()))} ({rows} rows) not in "
            f"{anchors_path} (anchor_id {', '.join(map(str, anchors.ids.tolist()))}); add the anchors "
            "or drop those rows"
        )
    tags = np.sort(frame["tag_id"].unique()).astype(np.int64)
    times = np.sort(frame[table.time_column].unique())
    per_channel: list[tuple[int | None, npt.NDArray[np.float64]]] = []
    for ch in chans:
        t_ch, _, r = table.to_array(anchors.ids, tags, channel=ch)
        dense = np.full((len(times), len(tags), len(anchors.ids)), np.nan)
        dense[np.searchsorted(times, t_ch)] = r
        per_channel.append((ch, dense))
    if mode is ChannelMode.FUSE and len(per_channel) > 1:
        fused = np.concatenate([r for _, r in per_channel], axis=2)
        blocks = [RangeBlock(None, np.tile(anchors.positions, (len(per_channel), 1)), fused)]
    else:
        blocks = [
            RangeBlock(ch if mode is ChannelMode.EACH else None, anchors.positions, r)
            for ch, r in per_channel
        ]
    inter = None
    if inter_path is not None:
        inter_table = InterRangeTable.read(inter_path)
        inter_time = time_column(inter_table.frame, str(inter_path))
        if inter_time != table.time_column:
            raise ConfigError(
                f"{inter_path}: time column {inter_time!r} differs from the ranges' {table.time_column!r}"
            )
        inter = inter_table.to_array(times, tags)
    return SolveInputs(anchors, table.time_column, times, tags, blocks, inter)


def _track_estimate(inputs: SolveInputs, block: RangeBlock, track: TrackMode, sigma: float) -> Estimate:
    from uwbswarm.tracking import track_ekf, track_flight

    times = np.asarray(inputs.times, dtype=np.float64)
    finite = np.isfinite(block.ranges) & (block.ranges > 0)
    if track is TrackMode.EKF:
        res = track_ekf(block.anchors, block.ranges, times, inputs.inter, sigma=sigma)
        cov = res.covariance[..., :3, :3]
        used = res.accepted_anchor.sum(axis=-1)
        pos, vel = res.positions, res.velocities
    else:
        # The smoother estimates per-channel anchor offsets, so it takes the table's M anchors and reads a
        # fused block's last axis as C channel blocks of them (channel-major), as build_inputs lays it out.
        base = inputs.anchors.positions
        flight = track_flight(base, block.ranges, times, inputs.inter)
        cov = flight.covariance
        used = (finite & ~flight.stale.reshape(finite.shape)).sum(axis=-1)
        pos, vel = flight.positions, flight.velocities
    ok = np.isfinite(pos).all(axis=-1)
    status = np.where(ok, "OK", "NO_ESTIMATE")
    return Estimate(pos, cov, used.astype(np.int64), status, vel)


def estimate_blocks(
    inputs: SolveInputs,
    method: Method | str = "auto",
    sigma: float | None = None,
    height: float | None = None,
    track: TrackMode | str = "none",
    args: argparse.Namespace | None = None,
) -> list[Estimate]:
    """Per block: per-epoch fixes, the joint cluster solve (with inter-tag ranges), or a track."""
    from uwbswarm.coop import ClusterStatus, solve_cluster_epochs
    from uwbswarm.solvers import solve

    mode = TrackMode.parse(track)
    if mode is not TrackMode.NONE and height is not None:
        raise ConfigError("--track does not support --2d; solve per epoch for a known height")
    if inputs.inter is not None and height is not None:
        raise ConfigError("--inter-ranges does not support --2d")
    sig = 0.1 if sigma is None else sigma
    blocks = inputs.blocks if args is None else progress(inputs.blocks, args, "solve", len(inputs.blocks))
    out = []
    for b in blocks:
        if mode is not TrackMode.NONE:
            out.append(_track_estimate(inputs, b, mode, sig))
        elif inputs.inter is not None:
            sol = solve_cluster_epochs(b.anchors, b.ranges, inputs.inter, sigma=sig)
            names = np.array([st.name for st in ClusterStatus])
            n_used = (sol.n_anchor + sol.n_inter).astype(np.int64)
            out.append(Estimate(sol.positions, sol.covariance, n_used, names[sol.status]))
        else:
            res = solve(b.anchors, b.ranges, method=method, sigma=sigma, height=height)
            out.append(Estimate.from_fix(res))
    return out


def fixes_frame(inputs: SolveInputs, results: list[Estimate]) -> pd.DataFrame:
    """The output table, one row per (epoch, tag[, channel]); ``vx, vy, vz`` when tracked."""
    import pandas as pd

    frames = []
    with_channel = any(b.channel is not None for b in inputs.blocks)
    n, k = len(inputs.times), len(inputs.tag_ids)
    for block, res in zip(inputs.blocks, results, strict=True):
        pos = res.positions.reshape(n * k, 3)
        sig = res.sigma.reshape(n * k, 3)
        data: dict[str, npt.ArrayLike] = {
            inputs.time_name: np.repeat(inputs.times, k),
            "tag_id": np.tile(inputs.tag_ids, n),
        }
        if with_channel:
            data["channel"] = np.full(n * k, -1 if block.channel is None else block.channel)
        data.update(
            x=pos[:, 0],
            y=pos[:, 1],
            z=pos[:, 2],
            sigma_x=sig[:, 0],
            sigma_y=sig[:, 1],
            sigma_z=sig[:, 2],
            n_ranges=res.n_ranges.reshape(-1),
            status=res.status.reshape(-1),
        )
        if res.velocities is not None:
            vel = res.velocities.reshape(n * k, 3)
            data.update(vx=vel[:, 0], vy=vel[:, 1], vz=vel[:, 2])
        frames.append(pd.DataFrame(data))
    out = pd.concat(frames, ignore_index=True)
    keys = [inputs.time_name, "tag_id"] + (["channel"] if with_channel else [])
    return out.sort_values(keys, kind="stable").reset_index(drop=True)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``solve`` subcommand."""
    p = sub.add_parser(
        "solve",
        help="fixes from anchor and range tables: per epoch, joint cluster or tracked",
        description=(
            "Read anchors (anchor_id, x, y, z in m) and ranges (epoch|t, tag_id, anchor_id, range_m "
            "[, channel]) and write one fix per epoch and tag (and channel with --channels each): "
            "epoch|t, tag_id, [channel,] x, y, z, sigma_x, sigma_y, sigma_z, n_ranges, status."
        ),
    )
    p.add_argument("--anchors", required=True, help="anchors table (.csv or .parquet)")
    p.add_argument("--ranges", required=True, help="ranges table (.csv or .parquet)")
    p.add_argument("--method", default="auto", choices=[m.value for m in Method], help="default auto")
    p.add_argument("--sigma", type=float, default=None, help="range standard deviation in m (default 0.1)")
    p.add_argument("--2d", dest="two_d", action="store_true", help="known height: solve x, y only")
    p.add_argument("--height", type=float, default=None, help="known height in m (with --2d)")
    p.add_argument("--channels", default="fuse", choices=[c.value for c in ChannelMode], help="default fuse")
    p.add_argument(
        "--inter-ranges",
        default=None,
        help="measured tag-tag ranges (epoch|t, tag_a, tag_b, range_m): solve the cluster jointly",
    )
    p.add_argument(
        "--track",
        default="none",
        choices=[t.value for t in TrackMode],
        help="none (per-epoch fixes, default), ekf (constant-velocity EKF), smoother (robust batch smoother)",
    )
    p.add_argument("-o", "--output", required=True, help="fixes table to write (.csv or .parquet)")
    add_format_option(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from uwbswarm.io.tables import write_table

    if args.two_d and args.height is None:
        raise ConfigError("--2d needs --height H (the known height in m)")
    if args.height is not None and not args.two_d:
        raise ConfigError("--height is only used with --2d")
    if args.sigma is not None and not args.sigma > 0:
        raise ConfigError(f"--sigma must be positive (m); got {args.sigma}")
    inputs = build_inputs(args.anchors, args.ranges, args.channels, args.inter_ranges)
    height = args.height if args.two_d else None
    results = estimate_blocks(inputs, args.method, args.sigma, height, args.track, args)
    table = fixes_frame(inputs, results)
    path = write_table(table, args.output)
    counts = table["status"].value_counts().to_dict()
    method = args.method if args.track == "none" else f"track-{args.track}"
    if args.inter_ranges is not None and args.track == "none":
        method = "cooperative"
    summary = {"output": str(path), "fixes": len(table), "method": method, "status": counts}
    if args.format == "json":
        print(json.dumps(summary, indent=2))
    else:
        status = ", ".join(f"{k} {v}" for k, v in counts.items())
        print(f"wrote {len(table)} fixes ({method}) to {path}: {status}")
    return 0
