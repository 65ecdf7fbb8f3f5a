"""``uwbswarm solve``: per-epoch fixes from tidy anchor and range tables.

Structured in three steps so that later options (inter-UAV ranges, tracking) slot in between:

1. :func:`build_inputs` reads ``anchors.csv`` and ``ranges.csv`` into dense arrays (one block per channel, or
   all channels fused into one block whose anchors are repeated per channel);
2. :func:`solve_blocks` runs the batched solver on every block;
3. :func:`fixes_frame` turns the results into the output table
   ``epoch|t, tag_id, [channel,] x, y, z, sigma_x, sigma_y, sigma_z, n_ranges, status``.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd

from uwbswarm.cli.common import add_format_option, progress
from uwbswarm.errors import ConfigError
from uwbswarm.io.tables import Anchors, RangeTable, read_anchors, write_table
from uwbswarm.solvers import FixResult, FixStatus, Method, solve

__all__ = [
    "ChannelMode",
    "RangeBlock",
    "SolveInputs",
    "build_inputs",
    "fixes_frame",
    "register",
    "solve_blocks",
]


class ChannelMode(StrEnum):
    """How several channels per epoch are used: ``fuse`` into one fix, or one fix per ``each`` channel."""

    FUSE = "fuse"
    EACH = "each"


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
    """

    anchors: Anchors
    time_name: str
    times: npt.NDArray[np.generic]
    tag_ids: npt.NDArray[np.int64]
    blocks: list[RangeBlock]


def build_inputs(
    anchors_path: str | Path, ranges_path: str | Path, channels: ChannelMode | str
) -> SolveInputs:
    """Read the tables and build the range blocks (all on a common time and tag axis)."""
    mode = ChannelMode(channels)
    anchors = read_anchors(anchors_path)
    table = RangeTable.read(ranges_path)
    chans: list[int | None] = list(table.channels) or [None]
    frame = table.frame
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
    return SolveInputs(anchors, table.time_column, times, tags, blocks)


def solve_blocks(
    inputs: SolveInputs,
    method: Method | str = "auto",
    sigma: float | None = None,
    height: float | None = None,
    args: argparse.Namespace | None = None,
) -> list[FixResult]:
    """Run the batched solver on every block (progress bar over blocks when ``args`` allows it)."""
    blocks = inputs.blocks if args is None else progress(inputs.blocks, args, "solve", len(inputs.blocks))
    return [solve(b.anchors, b.ranges, method=method, sigma=sigma, height=height) for b in blocks]


def fixes_frame(inputs: SolveInputs, results: list[FixResult]) -> pd.DataFrame:
    """The output table, one row per (epoch, tag[, channel])."""
    frames = []
    with_channel = any(b.channel is not None for b in inputs.blocks)
    n, k = len(inputs.times), len(inputs.tag_ids)
    names = np.array([s.name for s in FixStatus])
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
            n_ranges=res.n_used.reshape(-1),
            status=names[res.status.reshape(-1)],
        )
        frames.append(pd.DataFrame(data))
    out = pd.concat(frames, ignore_index=True)
    keys = [inputs.time_name, "tag_id"] + (["channel"] if with_channel else [])
    return out.sort_values(keys, kind="stable").reset_index(drop=True)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``solve`` subcommand."""
    p = sub.add_parser(
        "solve",
        help="per-epoch fixes from anchor and range tables",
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
    p.add_argument("-o", "--output", required=True, help="fixes table to write (.csv or .parquet)")
    add_format_option(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    if args.two_d and args.height is None:
        raise ConfigError("--2d needs --height H (the known height in m)")
    if args.height is not None and not args.two_d:
        raise ConfigError("--height is only used with --2d")
    if args.sigma is not None and not args.sigma > 0:
        raise ConfigError(f"--sigma must be positive (m); got {args.sigma}")
    inputs = build_inputs(args.anchors, args.ranges, args.channels)
    results = solve_blocks(inputs, args.method, args.sigma, args.height if args.two_d else None, args)
    table = fixes_frame(inputs, results)
    path = write_table(table, args.output)
    counts = table["status"].value_counts().to_dict()
    summary = {"output": str(path), "fixes": len(table), "method": args.method, "status": counts}
    if args.format == "json":
        print(json.dumps(summary, indent=2))
    else:
        status = ", ".join(f"{k} {v}" for k, v in counts.items())
        print(f"wrote {len(table)} fixes ({args.method}) to {path}: {status}")
    return 0
