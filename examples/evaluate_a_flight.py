"""Simulate one Zhang et al. formation flight, fix it with two methods and evaluate them.

Run: ``.venv/bin/python examples/evaluate_a_flight.py [OUT_DIR]`` (default ``example-report/``). It writes
``fixes.csv`` and ``truth.csv`` (tidy tables that ``uwbswarm evaluate --fixes fixes.csv --truth truth.csv``
also reads), an HTML report, and prints the metrics table.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

from uwbswarm.analysis.evaluate import evaluate_fixes, metrics_table, write_evaluation_report
from uwbswarm.io import TruthTable
from uwbswarm.sim import simulate_zhang_campaign, zhang_scene
from uwbswarm.solvers import solve


def main(out: Path) -> int:
    campaign = simulate_zhang_campaign(seed=1, flights=["straight"], static=False)
    flight = campaign.flights[0]
    anchors = zhang_scene(0).anchors
    truth_rows, fix_rows = [], []
    for channel in sorted(flight.ranges_m):
        truth = flight.truth_m[channel]  # (P, K, 3) m
        points, uavs, _ = truth.shape
        epoch, tag = np.meshgrid(np.arange(1, points + 1), np.arange(1, uavs + 1), indexing="ij")
        for method in ("anchor-ref", "auto"):
            fixes = solve(anchors, flight.ranges_m[channel], method=method).positions  # (P, K, 3)
            fix_rows.append(
                pd.DataFrame(
                    {
                        "epoch": epoch.ravel(),
                        "tag_id": tag.ravel(),
                        "channel": channel,
                        "method": method,
                        "x": fixes[..., 0].ravel(),
                        "y": fixes[..., 1].ravel(),
                        "z": fixes[..., 2].ravel(),
                    }
                )
            )
        # The UAVs hovered at slightly different spots on each channel: the truth has a channel column, and
        # evaluate matches fixes to truth on (epoch, tag_id, channel).
        truth_rows.append(
            pd.DataFrame(
                {
                    "epoch": epoch.ravel(),
                    "channel": channel,
                    "tag_id": tag.ravel(),
                    "x": truth[..., 0].ravel(),
                    "y": truth[..., 1].ravel(),
                    "z": truth[..., 2].ravel(),
                }
            )
        )
    fixes_df = pd.concat(fix_rows, ignore_index=True)
    out.mkdir(parents=True, exist_ok=True)
    fixes_df.to_csv(out / "fixes.csv", index=False)
    truth_table = TruthTable.from_frame(pd.concat(truth_rows, ignore_index=True))
    truth_table.write(out / "truth.csv")
    evaluation = evaluate_fixes(fixes_df, truth_table, group_by=["method"])
    print(metrics_table(evaluation, ("authors", "3d", "xy", "z")).to_text())
    report = write_evaluation_report(evaluation, out, inputs="simulated Zhang straight flight, seed 1")
    print(f"report: {report.index}")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("example-report")))
