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


def test_write_and_read_progress_reach_the_total(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from collections.abc import Iterable, Iterator

    from uwbswarm.analysis.demo import _counter
    from uwbswarm.io import read_dataset
    from uwbswarm.sim import write_synthetic_dataset

    shown: dict[str, list[int]] = {}

    def bar(items: Iterable[int], desc: str, total: int | None = None) -> Iterator[int]:
        for i in items:
            shown.setdefault(desc, []).append(i)
            yield i
        shown[desc].append(-1 if total is None else -total)  # the bar was closed

    campaign = simulate_zhang_campaign(3, quick=True, flights=["straight"])
    written = write_synthetic_dataset(tmp_path / "Data_set", campaign, progress=_counter(bar, "write"))
    read_dataset(tmp_path / "Data_set", progress=_counter(bar, "read"))
    n_mat = sum(1 for f in written.files if f.suffix == ".mat")
    assert shown["write"][:-1] == list(range(n_mat)) and shown["write"][-1] == -n_mat
    assert shown["read"][-1] < 0 and shown["read"][:-1] == list(range(-shown["read"][-1]))
