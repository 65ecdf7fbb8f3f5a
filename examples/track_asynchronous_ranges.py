"""Ranges that each come at their own time, through the one pipeline: windowed fixes, EKF and smoother.

Run: ``.venv/bin/python examples/track_asynchronous_ranges.py [OUT_DIR]`` (default ``example-async/``).
It simulates a tag flying a circle among 6 anchors, each link ranging at its own jittered 10-20 Hz with
dropouts, writes the range table (``t, tag_id, anchor_id, range_m``) and the truth, solves it three ways
with :func:`uwbswarm.pipeline.solve_ranges` (what ``uwbswarm solve`` runs), writes each estimate table and
prints the RMSE of each against the truth interpolated to its times (what ``uwbswarm evaluate`` does).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

from uwbswarm.io.estimates import write_estimates
from uwbswarm.io.tables import Anchors, RangeTable
from uwbswarm.pipeline import SolveOptions, solve_ranges

ANCHORS_M = np.array([[0, 0, 0.3], [12, 0, 2.6], [12, 9, 0.2], [0, 9, 2.9], [6, -1, 1.4], [6, 10, 0.8]])


def truth(t: np.ndarray) -> np.ndarray:
    """(N, 3) m: a 3 m circle at 1.5 m/s, 1.5 m high."""
    return np.stack([6 + 3 * np.cos(0.5 * t), 4.5 + 3 * np.sin(0.5 * t), 1.5 + 0 * t], axis=-1)


def main(out: Path) -> int:
    rng = np.random.default_rng(7)
    rows = []
    for m, anchor in enumerate(ANCHORS_M):
        rate = rng.uniform(10, 20)
        t = np.cumsum(rng.uniform(0.7, 1.3, 700) / rate)
        t = t[(t < 30.0) & (rng.random(len(t)) > 0.1)]
        r = np.linalg.norm(truth(t) - anchor, axis=1) + rng.normal(0, 0.1, len(t))
        rows.append(pd.DataFrame({"t": t, "tag_id": 1, "anchor_id": m + 1, "range_m": r}))
    out.mkdir(parents=True, exist_ok=True)
    table = RangeTable.from_frame(pd.concat(rows, ignore_index=True))
    table.write(out / "ranges.csv")
    anchors = Anchors(np.arange(1, len(ANCHORS_M) + 1), ANCHORS_M)
    print(f"{len(table.frame)} ranges, each at its own time")
    for track in ("none", "ekf", "smoother"):
        run = solve_ranges(anchors, table, options=SolveOptions(track=track))
        est = run.estimates[0]
        write_estimates(run.to_frame(), out / f"{track}.csv")
        err = np.linalg.norm(est.positions[:, 0] - truth(est.times), axis=1)
        late = est.times > 2.0  # after the tracks settle
        print(f"--track {track:<8} RMSE {np.sqrt(np.nanmean(err[late] ** 2)):.3f} m   {est.status_counts()}")
    for note in run.notes:
        print(f"  ({note})")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("example-async")))
