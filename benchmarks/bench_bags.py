"""Reading bags: messages per second of :func:`uwbswarm.io.bags.read_bag` against a plain rosbags loop.

Run: ``.venv/bin/python benchmarks/bench_bags.py [--quick]``.

Baseline, timed side by side in the same run: the loop every rosbags user writes, ``AnyReader`` over the same
topics with ``reader.deserialize`` on every message (what uwbswarm did before its column reader). uwbswarm's
time is the whole :func:`read_bag` call: container, every Range and pose message, twin merging and the tidy
tables. Target (the bag issue): at least 2e5 messages/s.

Bags: the two TIERS recordings (ROS 1 and their ROS 2 twins, when ``../shared/datasets`` is present, and an
MCAP copy of each ROS 2 twin with zstd chunks, as ``ros2 bag record`` writes them), and a synthetic recording
written here with rosbags, ROS 1 and ROS 2 (SQLite, MCAP, MCAP with zstd chunks): 16 directed Range links of
8 node pairs at 40 Hz and two mocap PoseStamped topics at 100 Hz for 10 minutes (--quick: 1 minute), about
5e5 messages, cached in ``benchmarks/.cache/bags``.

The ``path`` column says how uwbswarm read the container: ``bulk`` by its own index (``Ros1Index``,
``Sqlite2Index``, ``McapIndex``), ``rosbags`` message by message. Each MCAP bag is read a second time with
``McapIndex`` switched off (``mcap, via rosbags``): uwbswarm's MCAP reading before ``McapIndex``, in the same
run. The synthetic ROS 1 recording is also read with its index taken away, as a recorder killed before it
closed leaves it (``no index``, path ``chunks``: rebuilt from its chunks by :mod:`uwbswarm.io.bag_recover`);
rosbags refuses that bag, so its baseline is the same loop over the whole bag. The machine's load average
(``os.getloadavg``) is printed before and after: the timings are of one run on whatever else the machine is
doing.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from contextlib import nullcontext
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
CACHE = ROOT / "benchmarks" / ".cache" / "bags"
TIERS = ROOT.parent / "shared" / "datasets" / "tiers-uwb-relative"
TARGET = 2e5


def _synthetic(store: Any, minutes: float) -> list[tuple[str, str, int, Any]]:
    ty = store.types
    header, stamp = ty["std_msgs/msg/Header"], ty["builtin_interfaces/msg/Time"]
    rng, ps = ty["sensor_msgs/msg/Range"], ty["geometry_msgs/msg/PoseStamped"]
    pose, point, quat = (ty[f"geometry_msgs/msg/{n}"] for n in ("Pose", "Point", "Quaternion"))
    extra = {"seq": 0} if "seq" in header.__dataclass_fields__ else {}
    t0 = 1_700_000_000 * 10**9
    gen = np.random.default_rng(7)

    def hdr(ns: int) -> Any:
        return header(stamp=stamp(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="uwb", **extra)

    out = []
    span = int(minutes * 60 * 10**9)
    for a in range(1, 5):
        for b in (5, 6):
            for src, dst in ((a, b), (b, a)):
                for t in range(t0, t0 + span, 25_000_000):
                    r = float(gen.uniform(1, 5))
                    msg = rng(
                        header=hdr(t),
                        radiation_type=0,
                        field_of_view=0.0,
                        min_range=0.0,
                        max_range=0.0,
                        range=r,
                    )
                    out.append(
                        (f"/uwb/tof/n_{src}/n_{dst}/distance", "sensor_msgs/msg/Range", t + src * 1000, msg)
                    )
    for body in (1, 2):
        for t in range(t0, t0 + span, 10_000_000):
            p = pose(position=point(x=1.0, y=2.0, z=3.0), orientation=quat(x=0.0, y=0.0, z=0.0, w=1.0))
            out.append(
                (
                    f"/vrpn_client_node/uwb_0{body}/pose",
                    "geometry_msgs/msg/PoseStamped",
                    t + 7,
                    ps(header=hdr(t), pose=p),
                )
            )
    return sorted(out, key=lambda m: m[2])


def _plain_loop(path: Path, topics: set[str]) -> int:
    """The baseline: rosbags' AnyReader, deserialising every message of the topics."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    target = path.parent if path.name == "metadata.yaml" else path
    n = 0
    with AnyReader([target], default_typestore=get_typestore(Stores.ROS2_FOXY)) as reader:
        conns = [c for c in reader.connections if c.topic in topics]
        for conn, _t, raw in reader.messages(connections=conns):
            reader.deserialize(raw, conn.msgtype)
            n += 1
    return n


def _path(path: Path) -> str:
    """How read_bag reads the container: by uwbswarm's own index, or through rosbags."""
    from uwbswarm.io.bagcols import Ros1Index, Sqlite2Index
    from uwbswarm.io.bagfile import bag_path
    from uwbswarm.io.bagmcap import McapIndex

    bag = bag_path(path)
    index = Ros1Index.read(bag) if bag.is_file() else Sqlite2Index.read(bag) or McapIndex.read(bag)
    return "rosbags" if index is None else "bulk"


def _row(
    name: str, path: Path, truth: dict[str, int], *, no_mcap_index: bool = False, baseline: Path | None = None
) -> None:
    from uwbswarm.io import bag_messages
    from uwbswarm.io.bags import read_bag

    # McapIndex off: read_bag reads the MCAP bag through rosbags, as it did before McapIndex.
    index = bag_messages.McapIndex
    off = mock.patch.object(index, "read", return_value=None) if no_mcap_index else nullcontext()
    with off:
        how = "rosbags" if no_mcap_index else ("chunks" if baseline is not None else _path(path))
        t0 = time.perf_counter()
        tables = read_bag(path, truth_topics=truth)
        ours = time.perf_counter() - t0
    n = tables.n_messages + (0 if tables.truth is None else len(tables.truth.frame))
    topics = {t.topic for t in tables.times}
    t0 = time.perf_counter()
    n_plain = _plain_loop(baseline or path, topics)
    plain = time.perf_counter() - t0
    assert n_plain == n, (n_plain, n)
    rate, rate_plain = n / ours, n / plain
    ok = "meets" if rate >= TARGET else "MISSES"
    print(
        f"{name:<40} {how:>7} {n:>8}  {rate:>10.3g}  {rate_plain:>10.3g}  {rate / rate_plain:>6.1f}x  "
        f"{ok} >= {TARGET:.0e}",
        flush=True,
    )


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f} on {os.cpu_count()} cores"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a 1-minute synthetic recording")
    args = parser.parse_args()
    from bag_synthetic import copy_mcap, write_bag
    from uwbswarm.io.bags import read_bag

    minutes = 1.0 if args.quick else 10.0
    CACHE.mkdir(parents=True, exist_ok=True)
    truth2 = {"/vrpn_client_node/uwb_01/pose": 5, "/vrpn_client_node/uwb_02/pose": 6}
    bags = []
    for kind in ("ros1", "ros2", "mcap"):
        path = CACHE / (
            f"synthetic_{minutes:g}min.bag" if kind == "ros1" else f"synthetic_{minutes:g}min_{kind}"
        )
        if not path.exists():
            print(f"writing {path} ...", flush=True)
            write_bag(path, lambda s: _synthetic(s, minutes), kind)
        bags.append((f"synthetic {minutes:g} min {kind}", path, truth2))
    zstd = CACHE / f"synthetic_{minutes:g}min_mcap_zstd"
    if not zstd.exists():
        print(f"writing {zstd} ...", flush=True)
        copy_mcap(bags[1][1], zstd, compression="zstd")
    bags.append((f"synthetic {minutes:g} min mcap zstd", zstd, truth2))
    if TIERS.is_dir():
        for case in sorted(TIERS.iterdir()):
            if not case.is_dir():
                continue
            truth = {"/vrpn_client_node/uwb_01/pose": 5} if case.name.startswith("case2") else {}
            bags.append((f"TIERS {case.name[:5]} ros1", next((case / "ros1").glob("*.bag")), truth))
            ros2 = next(p for p in (case / "ros2").iterdir() if p.is_dir())
            bags.append((f"TIERS {case.name[:5]} ros2", ros2, truth))
            mcap = CACHE / f"tiers_{case.name}_mcap_zstd"
            if not mcap.exists():
                copy_mcap(ros2, mcap, compression="zstd")
            bags.append((f"TIERS {case.name[:5]} mcap zstd", mcap, truth))
    from bag_synthetic import unindexed

    killed = CACHE / f"synthetic_{minutes:g}min_no_index.bag"
    if not killed.exists():
        killed.write_bytes(unindexed(bags[0][1].read_bytes()))
    read_bag(bags[0][1])  # imports and first-call set-up outside the timings
    print(_load(), flush=True)
    print(f"{'bag':<40} {'path':>7} {'messages':>8}  {'uwbswarm/s':>10}  {'rosbags/s':>10}  {'ratio':>7}")
    for name, path, truth in bags:
        _row(name, path, truth)
        if "mcap" in name:
            _row(f"{name}, via rosbags", path, truth, no_mcap_index=True)
        if path == bags[0][1]:
            _row(f"synthetic {minutes:g} min ros1, no index", killed, truth, baseline=path)
    print(_load())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
