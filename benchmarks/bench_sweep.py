"""Monte Carlo sweep on Dask: serial baseline vs Dask threads vs a local dask.distributed cluster.

Target (issue 6): the distributed sweep gives the same numbers as a serial run with the same seeds. The sweep
is scene (Zhang outdoor / indoor, TIERS 3 m beacons) x noise (10 cm Gaussian, fitted Zhang flight model) x
flight (V formation, grid formation) x estimator (the authors' anchor-referenced LLS, Gauss-Newton) x 4
replicates = 96 tasks. Prints the tidy result (mean over replicates), the wall time of each scheduler and
its speed-up over the serial baseline timed in the same run, and whether all tables are identical.

Run: ``.venv/bin/python benchmarks/bench_sweep.py [--scheduler tcp://HOST:PORT]``
"""

from __future__ import annotations

import argparse
import sys
import time

import pandas as pd

from uwbswarm.sim.sweep import run_sweep, sweep_tasks


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--scheduler", help="also run on this dask.distributed scheduler")
    args = parser.parse_args()
    tasks = sweep_tasks(
        ["zhang-outdoor", "zhang-indoor", "tiers-3"],
        ["gaussian-0.1", "zhang-flight"],
        ["v", "grid"],
        ["anchor-ref", "gn"],
        replicates=4,
        seed=2025,
    )
    times: dict[str, float] = {}
    tables: dict[str, pd.DataFrame] = {}
    t0 = time.perf_counter()
    tables["serial"] = run_sweep(tasks, "serial")
    times["serial"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    tables["dask threads"] = run_sweep(tasks, "local")
    times["dask threads"] = time.perf_counter() - t0
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        run_sweep(tasks[:2], cluster.scheduler_address)  # warm the workers' imports
        t0 = time.perf_counter()
        tables["local cluster (2 procs)"] = run_sweep(tasks, cluster.scheduler_address)
        times["local cluster (2 procs)"] = time.perf_counter() - t0
    if args.scheduler:
        t0 = time.perf_counter()
        tables[args.scheduler] = run_sweep(tasks, args.scheduler)
        times[args.scheduler] = time.perf_counter() - t0
    agg = (
        tables["serial"]
        .groupby(["scene", "noise", "flight", "estimator"])[["median_3d_m", "p95_3d_m", "rms_axis_m"]]
        .mean()
        .reset_index()
    )
    print(f"{len(tasks)} tasks; fix errors (m), mean over replicates:")
    print(agg.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print()
    same = all(t.equals(tables["serial"]) for t in tables.values())
    for name, sec in times.items():
        print(f"{name:28} {sec:7.2f} s   speed-up vs serial {times['serial'] / sec:5.2f}x")
    print(f"\nall schedulers give identical tables: {same} (target: True)")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
