"""Load the whole shared Zhang 2025 copy into memory and time it against the 10 s target.

"Whole" means every flight, point and channel (per-point and flight-level files), every raw frame decoded and
cross-checked against the stored matrices, and the 1,120 static ranging captures decoded frame by frame.

Baseline, timed in the same run: a plain serial ``scipy.io.loadmat`` of every .mat file (no validation, no
hex conversion, no decoding), i.e. the floor any reader built on scipy pays. Also shown: the reader with one
thread against the default pool.

Run: ``.venv/bin/python benchmarks/bench_dataset_load.py [Data_set]``
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import scipy.io

from uwbswarm.io import read_dataset

TARGET_S = 10.0
REPEATS = 2
T = TypeVar("T")


def _default_root() -> Path:
    shared = Path(os.environ.get("UWBSWARM_SHARED", Path(__file__).resolve().parents[1].parent / "shared"))
    return shared / "datasets" / "zhang2025" / "Data_set"


def _best(fn: Callable[[], T], repeats: int = REPEATS) -> tuple[float, T]:
    """Best wall time of ``repeats`` runs (the machine is shared), and the last result."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return min(times), result


def main() -> int:
    root = Path(sys.argv[1]) if len(sys.argv) > 1 else _default_root()
    if not root.is_dir():
        print(f"shared copy not found at {root}; pass the Data_set/ folder", file=sys.stderr)
        return 1
    files = sorted(root.rglob("*.mat"))
    t_base, _ = _best(lambda: [scipy.io.loadmat(f) for f in files])
    t_one, _ = _best(lambda: read_dataset(root, workers=1))
    t_pool, ds = _best(lambda: read_dataset(root))
    n_meas = sum(len(f.measurements) for f in ds.flights)
    n_frames = sum(len(s.offsets) for s in ds.static)
    print(f"dataset: {root}")
    print(
        f"  {ds.files_read} .mat files; {len(ds.flights)} flights, {n_meas} per-point measurements, "
        f"{len(ds.static)} static captures with {n_frames} frames"
    )
    print(f"  cross-check mismatches: {len(ds.mismatches)}; problems: {len(ds.problems)}")
    print(f"baseline  serial scipy.io.loadmat of {len(files)} files (no decoding): {t_base:6.2f} s")
    print(f"uwbswarm  read_dataset, 1 thread:     {t_one:6.2f} s  ({t_one / t_base:4.2f}x baseline)")
    print(f"uwbswarm  read_dataset, default pool: {t_pool:6.2f} s  ({t_pool / t_base:4.2f}x baseline)")
    verdict = "meets" if t_pool < TARGET_S else "MISSES"
    print(
        f"target    < {TARGET_S:.0f} s for the whole copy: {verdict} ({t_pool / TARGET_S:.0%} of the budget)"
    )
    return 0 if t_pool < TARGET_S else 1


if __name__ == "__main__":
    sys.exit(main())
