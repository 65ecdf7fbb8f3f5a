"""``SolveOptions(biases=...)``: the bias table is removed before any estimator sees the ranges."""

from __future__ import annotations

import numpy as np
import pandas as pd

from uwbswarm.io.biases import RangeBiases
from uwbswarm.io.tables import Anchors, InterRangeTable, RangeTable
from uwbswarm.pipeline import SolveOptions, solve_ranges

BOX = np.array(
    [[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0], [0, 0, 7.9], [18, 0, 7.9], [18, 12, 7.9], [0, 12, 7.9]],
    dtype=float,
)
EXACT_M = 1e-6


def test_per_channel_offsets_are_removed_before_the_fix() -> None:
    rng = np.random.default_rng(0)
    truth = rng.uniform([2, 2, 2], [16, 10, 6], (4, 2, 3))
    offset = {2: rng.uniform(0.1, 0.4, 8), 3: rng.uniform(0.1, 0.4, 8)}
    rows = []
    for n in range(4):
        for k in range(2):
            d = np.linalg.norm(truth[n, k] - BOX, axis=1)
            for ch in (2, 3):
                rows += [(n, k + 1, m + 1, ch, d[m] + offset[ch][m] + 0.05) for m in range(8)]
    ranges = RangeTable.from_frame(
        pd.DataFrame(rows, columns=["epoch", "tag_id", "anchor_id", "channel", "range_m"])
    )
    table = pd.DataFrame(
        {
            "anchor_id": [*range(1, 9), *range(1, 9), pd.NA, pd.NA],
            "tag_id": [pd.NA] * 16 + [1, 2],
            "channel": [2] * 8 + [3] * 8 + [pd.NA, pd.NA],
            "bias_m": [*offset[2], *offset[3], 0.05, 0.05],
        }
    )
    opts = SolveOptions(channels="each", method="gn", biases=RangeBiases.from_frame(table))
    run = solve_ranges(Anchors(np.arange(1, 9), BOX), ranges, options=opts)
    for est in run.estimates:
        np.testing.assert_allclose(est.positions, truth, atol=EXACT_M)
    assert any("range offsets removed" in n for n in run.notes)


def test_inter_node_ranges_get_their_nodes_offsets() -> None:
    anchors = Anchors(np.arange(1, 9), BOX)
    truth = np.array([[5.0, 5.0, 3.0], [9.0, 6.0, 3.5]])
    rows = []
    for k in range(2):
        d = np.linalg.norm(truth[k] - BOX, axis=1)
        rows += [(0, k + 11, m + 1, d[m] + 0.2) for m in range(8)]  # the tags' delay 0.1 + anchors' 0.1
    inter = [(0, 11, 12, float(np.linalg.norm(truth[0] - truth[1])) + 0.2)]
    ranges = RangeTable.from_frame(pd.DataFrame(rows, columns=["epoch", "tag_id", "anchor_id", "range_m"]))
    tags = InterRangeTable.from_frame(pd.DataFrame(inter, columns=["epoch", "node_a", "node_b", "range_m"]))
    table = pd.DataFrame(
        {"anchor_id": [*range(1, 9), pd.NA, pd.NA], "tag_id": [pd.NA] * 8 + [11, 12], "bias_m": [0.1] * 10}
    )
    run = solve_ranges(anchors, ranges, tags, SolveOptions(biases=RangeBiases.from_frame(table)))
    np.testing.assert_allclose(run.estimates[0].positions[0], truth, atol=1e-4)


def _priors_said(run: object) -> str:
    notes: list[str] = run.notes  # type: ignore[attr-defined]
    return next(n for n in notes if n.startswith("covariances include range-bias priors"))


def test_a_table_keeps_the_priors_of_what_it_does_not_name() -> None:
    """A table of the tags' delays alone says nothing of the links: they keep their 0.1 m prior (it read
    0, and TIERS case 2's smoother covered 13 % of its errors); rows of nodes the solve lacks count for
    nothing and are said."""
    rng = np.random.default_rng(3)
    truth = rng.uniform([2, 2, 2], [16, 10, 6], (6, 3))
    rows = [
        (n, 1, m + 1, float(np.linalg.norm(truth[n] - BOX[m]) + 0.3 + rng.normal(0, 0.05)))
        for n in range(6)
        for m in range(8)
    ]
    ranges = RangeTable.from_frame(pd.DataFrame(rows, columns=["epoch", "tag_id", "anchor_id", "range_m"]))
    rows_of = {"anchor_id": [pd.NA, 9], "tag_id": [1, pd.NA], "bias_m": [0.3, 0.1], "sigma_m": [0.02, 0.01]}
    tags_only = RangeBiases.from_frame(pd.DataFrame(rows_of))
    run = solve_ranges(Anchors(np.arange(1, 9), BOX), ranges, None, SolveOptions(biases=tags_only))
    assert "range-bias priors of 0.1 m per link and 0.02 m per tag" in _priors_said(run)
    removed = next(n for n in run.notes if n.startswith("range offsets removed"))
    assert removed.endswith("1 rows of the bias table; 1 rows of nodes not in these ranges (not used)")
    rows_of = {"anchor_id": list(range(1, 9)), "tag_id": [pd.NA] * 8, "bias_m": 0.0, "sigma_m": 0.03}
    anchors_only = RangeBiases.from_frame(pd.DataFrame(rows_of))
    run = solve_ranges(Anchors(np.arange(1, 9), BOX), ranges, None, SolveOptions(biases=anchors_only))
    # The tags' delays are not in it: their common bias is still estimated (it was stated 0).
    assert "range-bias priors of 0.03 m per link and the estimate's deviation per tag" in _priors_said(run)
