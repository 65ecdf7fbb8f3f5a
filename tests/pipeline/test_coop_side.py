"""The side prior of coplanar anchors in a joint (cluster) solve: the whole cluster's mirror fits as well."""

from __future__ import annotations

import numpy as np
import pandas as pd

from uwbswarm.io.tables import Anchors, InterRangeTable, RangeTable
from uwbswarm.pipeline import SolveOptions, solve_ranges

FLOOR = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 10.0, 0.0], [0.0, 10.0, 0.0]])


def _cluster(n: int = 10, k: int = 4) -> tuple[np.ndarray, RangeTable, InterRangeTable]:
    rng = np.random.default_rng(4)
    truth = rng.uniform([2.0, 2.0, 1.5], [8.0, 8.0, 3.0], (k, 3))[None] + np.zeros((n, 1, 1))
    r = np.linalg.norm(truth[:, :, None] - FLOOR[None, None], axis=-1) + rng.normal(0.0, 0.02, (n, k, 4))
    e, t, a = np.meshgrid(np.arange(1, n + 1), np.arange(11, 11 + k), np.arange(1, 5), indexing="ij")
    ranges = pd.DataFrame(
        {"epoch": e.ravel(), "tag_id": t.ravel(), "anchor_id": a.ravel(), "range_m": r.ravel()}
    )
    ia, ib = np.triu_indices(k, 1)
    q = np.linalg.norm(truth[:, ia] - truth[:, ib], axis=-1) + rng.normal(0.0, 0.02, (n, len(ia)))
    inter = pd.DataFrame(
        {
            "epoch": np.repeat(np.arange(1, n + 1), len(ia)),
            "node_a": np.tile(ia + 11, n),
            "node_b": np.tile(ib + 11, n),
            "range_m": q.ravel(),
        }
    )
    return truth, RangeTable.from_frame(ranges), InterRangeTable.from_frame(inter)


def test_the_cluster_is_put_on_the_stated_side_of_coplanar_anchors() -> None:
    """Four floor anchors: a cluster and its mirror below the floor fit every range alike. The default
    side (above) and a stated ``--side below`` each get the whole cluster, tag-tag distances kept."""
    truth, ranges, inter = _cluster()
    anchors = Anchors(np.arange(1, 5), FLOOR)
    for side, sign in ((None, 1.0), ("below", -1.0)):
        run = solve_ranges(anchors, ranges, inter, SolveOptions(side=side, tag_bias=0.0))
        est = run.estimates[0]
        expected = truth * np.array([1.0, 1.0, sign])
        assert np.sqrt(np.mean(np.sum((est.positions - expected) ** 2, axis=-1))) < 0.1
        d = np.linalg.norm(est.positions[:, 0] - est.positions[:, 1], axis=-1)
        np.testing.assert_allclose(d, np.linalg.norm(truth[:, 0] - truth[:, 1], axis=-1), atol=0.1)
        if sign < 0:
            assert any("moved to the side below" in note for note in run.notes)
