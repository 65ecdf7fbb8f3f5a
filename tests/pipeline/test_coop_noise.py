"""The noise scale of a joint (cluster) solve of snapshots: read from its anchor and inter-tag residuals."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd

from uwbswarm.io.tables import Anchors, InterRangeTable, RangeTable
from uwbswarm.pipeline import SolveOptions, solve_ranges

BOX = np.array(
    [[0, 0, 0], [20, 0, 0], [20, 20, 0], [0, 20, 0], [0, 0, 8], [20, 0, 8], [20, 20, 8], [0, 20, 8]],
    dtype=np.float64,
)
SIGMA_M = 0.05


def test_three_anchors_per_tag_read_the_noise_from_the_inter_tag_ranges_too() -> None:
    """With three anchors per tag, the anchor ranges place each tag almost exactly and the inter-tag ranges
    hold the redundancy: their anchor residuals alone read the noise 20-70 % low."""
    rng = np.random.default_rng(11)
    n, k = 40, 6
    start = rng.uniform([3.0, 3.0, 1.5], [17.0, 17.0, 6.5], (k, 3))
    truth = start[None] + np.linspace(0.0, 2.0, n)[:, None, None]
    r = np.linalg.norm(truth[:, :, None] - BOX[None, None], axis=-1) + rng.normal(0.0, SIGMA_M, (n, k, 8))
    for kk in range(k):
        r[:, kk, [(kk + j) % 8 for j in range(5)]] = np.nan
    e, t, a = np.meshgrid(np.arange(1, n + 1), np.arange(101, 101 + k), np.arange(1, 9), indexing="ij")
    ranges = pd.DataFrame(
        {"epoch": e.ravel(), "tag_id": t.ravel(), "anchor_id": a.ravel(), "range_m": r.ravel()}
    )
    ia, ib = np.triu_indices(k, 1)
    q = np.linalg.norm(truth[:, ia] - truth[:, ib], axis=-1) + rng.normal(0.0, SIGMA_M, (n, len(ia)))
    inter = pd.DataFrame(
        {
            "epoch": np.repeat(np.arange(1, n + 1), len(ia)),
            "node_a": np.tile(ia + 101, n),
            "node_b": np.tile(ib + 101, n),
            "range_m": q.ravel(),
        }
    )
    run = solve_ranges(
        Anchors(np.arange(1, 9), BOX),
        RangeTable.from_frame(ranges.dropna()),
        InterRangeTable.from_frame(inter),
        SolveOptions(),
    )
    said = next(x for x in run.notes if "range noise scale" in x)
    scale = float(re.search(r"range noise scale ([0-9.]+) m", said).group(1))  # type: ignore[union-attr]
    assert 0.9 * SIGMA_M <= scale <= 1.15 * SIGMA_M
    assert run.status_counts().get("OK", 0) >= 0.9 * n * k
