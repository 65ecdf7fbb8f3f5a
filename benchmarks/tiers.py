"""The TIERS UWB relative-localization recordings as tidy CSV tables: real asynchronous benchmark fixtures.

Run: ``.venv/bin/python benchmarks/tiers.py [--root DIR] [--cache DIR]``. Writes the tables of both cases
into the cache, checks that each ROS 1 bag and its ROS 2 twin give identical tables, and prints what a
positioning engineer needs to know about the data, measured from it. Bags are read by
:mod:`uwbswarm.io.bags` (which also holds the twin-merge rule). Needs the shared copy
``<shared>/datasets/tiers-uwb-relative`` (``<shared>`` is ``$UWBSWARM_SHARED``, default
``<repo>/../shared``); its README documents topics, node ids and time quirks.

A benchmark imports it (``benchmarks/`` is on ``sys.path`` when a script there runs)::

    from tiers import TiersUnavailable, tiers_tables
    try:
        paths = tiers_tables("case2_inside_over_parallel")
    except TiersUnavailable as err:
        print(f"skipped: {err}")

Tables (every ``t`` is the bag receive time in seconds since the Unix epoch, written exactly from the bag's
integer nanoseconds; positions in metres, mocap frame ``world``, z up):

================  =====================================  ===================================================
case / file       columns                                rows
================  =====================================  ===================================================
case2 anchors     ``anchor_id, x, y, z``                 nodes 1-4 at the constant ``/platform_0K`` positions
case2 ranges      ``t, tag_id, anchor_id, range_m``      one per measurement (twins merged), tags 5 and 6
case2 truth       ``t, tag_id, x, y, z``                 mocap ``uwb_01`` -> tag 5, ``uwb_02`` -> tag 6
case4 inter       ``t, node_a, node_b, range_m``         one per measurement, ``node_a < node_b``, nodes 1-8
case4 truth       ``t, tag_id, x, y, z``                 mocap ``turtlebotK`` -> node K, K = 1..7
case4 nodes_mean  ``anchor_id, x, y, z``                 mean mocap position of nodes 1-7
================  =====================================  ===================================================

Node 8 of case 4 has no mocap body: it rides on turtlebot 5 about 0.33 m from node 5, so it gets no truth
(turtlebot 5's pose would be 0.33 m wrong). Mocap poses are the rigid bodies' marker centroids, not the
antennas: part of each link's range bias is that offset. Ranges are float32 in the bags and written with the
shortest text that reads back as the same float32.

The case 2 files load with :mod:`uwbswarm.io.tables` as they are (``read_anchors``, ``RangeTable.read``,
``TruthTable.read``). ``inter.csv`` names its link columns ``node_a, node_b`` (every node both ranges and is
ranged), as ``InterRangeTable.read`` does.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from _tiers_facts import case2_report, case4_report, stamp_offsets
from uwbswarm.errors import DatasetError
from uwbswarm.io.bags import LinkMerge, merge_twins, read_messages

__all__ = [
    "CASE2",
    "CASE4",
    "CASES",
    "BagContents",
    "LinkMerge",
    "TiersUnavailable",
    "TwinCheck",
    "bag_paths",
    "check_twins",
    "dataset_root",
    "extract_case2",
    "extract_case4",
    "merge_twins",
    "read_bag",
    "tiers_tables",
]

CASE2 = "case2_inside_over_parallel"
CASE4 = "case4_test1"
CASES = (CASE2, CASE4)
#: Bump when a table's content or layout changes: cached tables of another version are rebuilt.
FORMAT_VERSION = 1
CASE2_TAG_BODIES = {"uwb_01": 5, "uwb_02": 6}
CASE2_ANCHORS = (1, 2, 3, 4)
CASE4_NODES_WITH_BODY = tuple(range(1, 8))

_POSE_TOPIC = re.compile(r"^/vrpn_client_node/([^/]+)/pose$")
_PLATFORM_TOPIC = re.compile(r"^/platform_(\d+)$")


class TiersUnavailable(DatasetError):
    """The shared TIERS copy is missing: a benchmark skips with this message."""


@dataclass(frozen=True, slots=True)
class BagContents:
    """The messages of one bag that the tables need, in receive order.

    Attributes
    ----------
    ranges : pandas.DataFrame
        ``src, dst, t_ns, stamp_ns, range_m``: one row per ``/uwb/tof/n_src/n_dst/distance`` message;
        ``t_ns`` is the receive time and ``stamp_ns`` the header stamp (int64 ns), ``range_m`` float32 (m).
    poses : pandas.DataFrame
        ``body, t_ns, stamp_ns, x, y, z``: one row per pose message; ``body`` is the vrpn body name
        (``uwb_01``, ``turtlebot3``) or ``platform_0K`` for the constant platform topics (m).
    """

    ranges: pd.DataFrame
    poses: pd.DataFrame


@dataclass(frozen=True, slots=True)
class TwinCheck:
    """Whether a case's ROS 1 bag and ROS 2 twin give identical tables (byte-identical CSV files)."""

    case: str
    identical: bool
    differing: tuple[str, ...]


def dataset_root() -> Path:
    """The shared TIERS folder, ``$UWBSWARM_SHARED/datasets/tiers-uwb-relative``.

    ``UWBSWARM_SHARED`` defaults to ``<repo>/../shared``, as for the tests.
    """
    shared = Path(os.environ.get("UWBSWARM_SHARED", Path(__file__).resolve().parents[2] / "shared"))
    return shared / "datasets" / "tiers-uwb-relative"


def bag_paths(case: str, root: Path | None = None) -> tuple[Path, Path]:
    """The ROS 1 bag file and the ROS 2 bag folder of ``case``.

    Raises
    ------
    TiersUnavailable
        When the case folder or one of its bags is missing.
    """
    if case not in CASES:
        raise DatasetError(f"unknown TIERS case {case!r}; valid cases are {', '.join(CASES)}")
    folder = (root or dataset_root()) / case
    ros1 = sorted((folder / "ros1").glob("*.bag"))
    ros2 = sorted(p for p in (folder / "ros2").glob("*") if (p / "metadata.yaml").is_file())
    if len(ros1) != 1 or len(ros2) != 1:
        raise TiersUnavailable(
            f"TIERS case {case}: expected one ros1/*.bag and one ros2/<name>/ bag under {folder}, found "
            f"{len(ros1)} and {len(ros2)} (set UWBSWARM_SHARED to the folder holding datasets/)"
        )
    return ros1[0], ros2[0]


def read_bag(bag_path: Path) -> BagContents:
    """Read the range and pose messages of a ROS 1 ``.bag`` or a ROS 2 bag folder (:mod:`uwbswarm.io.bags`).

    Raises
    ------
    DatasetError
        When the bag cannot be read.
    """
    msgs = read_messages(bag_path, pose_topics=None)
    poses = msgs.poses[
        msgs.poses["source"].map(lambda t: bool(_POSE_TOPIC.match(t) or _PLATFORM_TOPIC.match(t)))
    ]
    body = poses["source"].map(lambda t: m[1] if (m := _POSE_TOPIC.match(t)) else t.lstrip("/"))
    return BagContents(
        msgs.ranges.drop(columns="topic").reset_index(drop=True),
        poses.assign(body=body)[["body", "t_ns", "stamp_ns", "x", "y", "z"]].reset_index(drop=True),
    )


def _time_text(t_ns: pd.Series) -> pd.Series:
    """Receive times as exact decimal seconds (``1679674649.755816368``): no float rounding in the file."""
    t = t_ns.to_numpy(dtype=np.int64)
    return pd.Series([f"{s}.{f:09d}" for s, f in zip(t // 1_000_000_000, t % 1_000_000_000, strict=True)])


def _float32_text(values: pd.Series) -> pd.Series:
    return pd.Series([np.format_float_positional(np.float32(v), unique=True) for v in values])


def _write(frame: pd.DataFrame, path: Path) -> Path:
    frame.to_csv(path, index=False, lineterminator="\n")
    return path


def _truth(poses: pd.DataFrame, bodies: dict[str, int]) -> pd.DataFrame:
    sel = poses[poses["body"].isin(list(bodies))].copy()
    missing = sorted(set(bodies) - set(sel["body"]))
    if missing:
        raise DatasetError(f"no mocap pose topic for bodies {missing}")
    sel["tag_id"] = sel["body"].map(bodies)
    sel = sel.sort_values(["t_ns", "tag_id"], kind="stable", ignore_index=True)
    return pd.DataFrame(
        {"t": _time_text(sel["t_ns"]), "tag_id": sel["tag_id"], "x": sel["x"], "y": sel["y"], "z": sel["z"]}
    )


def extract_case2(bag_path: Path, out_dir: Path) -> dict[str, Path]:
    """Write ``anchors.csv``, ``ranges.csv`` and ``truth.csv`` of ``case2_inside_over_parallel``.

    Parameters
    ----------
    bag_path : Path
        The ROS 1 ``.bag`` or the ROS 2 bag folder.
    out_dir : Path
        Folder to write into (created).

    Returns
    -------
    dict of str to Path
        ``{"anchors": ..., "ranges": ..., "truth": ...}``. The twin counts come from :func:`merge_twins`.

    Raises
    ------
    DatasetError
        When a platform topic is missing or not constant, or a link is not between a responder (1-4) and
        a tag (5, 6).
    """
    bag = read_bag(bag_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for k in CASE2_ANCHORS:
        p = bag.poses.loc[bag.poses["body"] == f"platform_{k:02d}", ["x", "y", "z"]].to_numpy()
        if len(p) == 0 or np.ptp(p, axis=0).max() > 1e-9:
            raise DatasetError(
                f"{bag_path}: /platform_{k:02d} is missing or not constant ({len(p)} messages)"
            )
        rows.append((k, *p[0]))
    anchors = pd.DataFrame(rows, columns=["anchor_id", "x", "y", "z"])
    merged = merge_twins(bag.ranges).table
    tags = list(CASE2_TAG_BODIES.values())
    bad = merged[~merged["node_a"].isin(CASE2_ANCHORS) | ~merged["node_b"].isin(tags)]
    if len(bad):
        links = sorted(set(zip(bad["node_a"], bad["node_b"], strict=True)))
        raise DatasetError(f"{bag_path}: links {links} are not responder (1-4) to tag (5, 6)")
    ranges = pd.DataFrame(
        {
            "t": _time_text(merged["t_ns"]),
            "tag_id": merged["node_b"],
            "anchor_id": merged["node_a"],
            "range_m": _float32_text(merged["range_m"]),
        }
    )
    return {
        "anchors": _write(anchors, out_dir / "anchors.csv"),
        "ranges": _write(ranges, out_dir / "ranges.csv"),
        "truth": _write(_truth(bag.poses, CASE2_TAG_BODIES), out_dir / "truth.csv"),
    }


def extract_case4(bag_path: Path, out_dir: Path) -> dict[str, Path]:
    """Write ``inter.csv``, ``truth.csv`` and ``nodes_mean.csv`` of ``case4_test1`` (8 static nodes).

    Node K = 1..7 is turtlebot K. Node 8 rides on turtlebot 5 (its range to node 5 stays near 0.33 m) and
    has no body of its own, so it has no truth row and no mean position.

    Parameters
    ----------
    bag_path : Path
        The ROS 1 ``.bag`` or the ROS 2 bag folder.
    out_dir : Path
        Folder to write into (created).

    Returns
    -------
    dict of str to Path
        ``{"inter": ..., "truth": ..., "nodes_mean": ...}``.
    """
    bag = read_bag(bag_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    merged = merge_twins(bag.ranges).table
    inter = pd.DataFrame(
        {
            "t": _time_text(merged["t_ns"]),
            "node_a": merged["node_a"],
            "node_b": merged["node_b"],
            "range_m": _float32_text(merged["range_m"]),
        }
    )
    bodies = {f"turtlebot{k}": k for k in CASE4_NODES_WITH_BODY}
    truth = _truth(bag.poses, bodies)
    means = truth.groupby("tag_id")[["x", "y", "z"]].mean().reset_index()
    return {
        "inter": _write(inter, out_dir / "inter.csv"),
        "truth": _write(truth, out_dir / "truth.csv"),
        "nodes_mean": _write(means.rename(columns={"tag_id": "anchor_id"}), out_dir / "nodes_mean.csv"),
    }


_EXTRACT = {CASE2: extract_case2, CASE4: extract_case4}
_FILES = {CASE2: ("anchors", "ranges", "truth"), CASE4: ("inter", "truth", "nodes_mean")}


def tiers_tables(case: str, cache_dir: Path | None = None, root: Path | None = None) -> dict[str, Path]:
    """The tables of ``case``, extracted from its ROS 1 bag once and then read from a cache folder.

    The cache (default ``benchmarks/.cache/tiers/<case>/``) holds the CSV files and ``source.json``
    (bag path, size, mtime, :data:`FORMAT_VERSION`); it is rebuilt when any of those changes.

    Parameters
    ----------
    case : str
        ``"case2_inside_over_parallel"`` or ``"case4_test1"``.
    cache_dir : Path, optional
        Folder for this case's tables.
    root : Path, optional
        The TIERS folder (default :func:`dataset_root`).

    Returns
    -------
    dict of str to Path
        Case 2: ``anchors, ranges, truth``; case 4: ``inter, truth, nodes_mean``.

    Raises
    ------
    TiersUnavailable
        When the dataset folder is missing: a benchmark skips with ``str(err)`` as the reason.
    """
    bag, _ = bag_paths(case, root)
    out = cache_dir or Path(__file__).resolve().parent / ".cache" / "tiers" / case
    stat = bag.stat()
    source = {"format": FORMAT_VERSION, "bag": str(bag), "size": stat.st_size, "mtime_ns": stat.st_mtime_ns}
    paths = {name: out / f"{name}.csv" for name in _FILES[case]}
    try:
        cached = json.loads((out / "source.json").read_text())
        if cached == source and all(p.is_file() for p in paths.values()):
            return paths
    except (OSError, ValueError):
        pass
    out.parent.mkdir(parents=True, exist_ok=True)
    # Extract beside the cache and swap it in, so an interrupted run never leaves a half-written cache.
    tmp = Path(tempfile.mkdtemp(prefix=f".{case}-", dir=out.parent))
    try:
        _EXTRACT[case](bag, tmp)
        (tmp / "source.json").write_text(json.dumps(source, indent=1) + "\n")
        shutil.rmtree(out, ignore_errors=True)
        tmp.rename(out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return paths


def check_twins(case: str, root: Path | None = None) -> TwinCheck:
    """Extract ``case`` from its ROS 1 bag and from its ROS 2 twin and compare the CSV files byte for byte."""
    ros1, ros2 = bag_paths(case, root)
    with tempfile.TemporaryDirectory() as tmp:
        a = _EXTRACT[case](ros1, Path(tmp) / "ros1")
        b = _EXTRACT[case](ros2, Path(tmp) / "ros2")
        differing = tuple(name for name in a if a[name].read_bytes() != b[name].read_bytes())
    return TwinCheck(case, not differing, differing)


def main(argv: list[str] | None = None) -> int:
    """Extract both cases into the cache, check the ROS 1 / ROS 2 twins and print the facts; exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=None, help="the tiers-uwb-relative folder")
    parser.add_argument("--cache", type=Path, default=None, help="cache folder (one subfolder per case)")
    args = parser.parse_args(argv)
    try:
        for case in CASES:
            paths = tiers_tables(case, args.cache / case if args.cache else None, args.root)
            ros1, _ = bag_paths(case, args.root)
            bag = read_bag(ros1)
            merge = merge_twins(bag.ranges)
            twins = check_twins(case, args.root)
            t = merge.table["t_ns"].to_numpy() * 1e-9
            print(f"== {case}  ({paths[_FILES[case][0]].parent})")
            print(
                "  ROS 1 bag and ROS 2 twin: "
                + ("identical tables" if twins.identical else f"DIFFER in {', '.join(twins.differing)}")
            )
            print(
                f"  {merge.n_messages} range messages -> {len(merge.table)} measurements:"
                f" {merge.n_merged} twin pairs merged, {merge.n_single} without a twin,"
                f" {merge.n_conflict} conflicting; twins received <= {merge.receive_gap_max_s * 1e3:.1f} ms"
                f" apart, stamps <= {merge.stamp_gap_max_s * 1e3:.2f} ms"
            )
            print(f"  ranges: {t.min():.3f} .. {t.max():.3f} s ({t.max() - t.min():.2f} s)")
            for kind, g in stamp_offsets(bag.ranges, bag.poses).groupby("kind", sort=False):
                if g["all_zero"].all():
                    print(f"  stamp - receive, {kind} ({len(g)} topics): every stamp is 0")
                    continue
                print(
                    f"  stamp - receive, {kind} ({len(g)} topics): median {g['median_s'].min():+.6f} .."
                    f" {g['median_s'].max():+.6f} s, spread within a topic"
                    f" <= {g['spread_s'].max() * 1e3:.1f} ms"
                )
            print("\n".join((case2_report if case == CASE2 else case4_report)(paths)))
    except DatasetError as err:
        print(f"tiers: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
