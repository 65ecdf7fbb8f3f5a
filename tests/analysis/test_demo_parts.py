"""Pieces of the demo: raw-frame check, TIERS split over processes, device stage tables."""

from __future__ import annotations

import numpy as np
import pytest

from uwbswarm.analysis.demo import check_raw_frames, run_tiers_parallel
from uwbswarm.sim import campaign_to_dataset, simulate_zhang_campaign


def test_raw_frames_match_range_matrices() -> None:
    ds = campaign_to_dataset(simulate_zhang_campaign(3, quick=True, flights=["climb"], static=False))
    frames, mismatches = check_raw_frames(ds)
    assert (frames, mismatches) == (120, 0)


@pytest.mark.slow
def test_tiers_parallel_equals_serial() -> None:
    a = run_tiers_parallel(11, quick=True, workers=1)
    b = run_tiers_parallel(11, quick=True, workers=2)
    assert [e.name for e in a.experiments] == [e.name for e in b.experiments]
    for x, y in zip(a.experiments, b.experiments, strict=True):
        np.testing.assert_array_equal(x.result.estimate, y.result.estimate)
