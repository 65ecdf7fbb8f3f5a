"""Offsets from a static test at known distances."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from uwbswarm.calibration import calibrate_static
from uwbswarm.errors import DatasetError


def test_node_offsets_from_known_distances() -> None:
    rng = np.random.default_rng(0)
    anchor_delay = {1: 0.10, 2: 0.25}
    tag_delay = {7: 0.05, 8: 0.15}
    rows = []
    for a, da in anchor_delay.items():
        for t, dt in tag_delay.items():
            for true in (3.0, 6.0, 9.0):
                r = true + da + dt + rng.normal(0, 0.02, 50)
                rows += [(a, t, true, v) for v in r]
    frame = pd.DataFrame(rows, columns=["anchor_id", "tag_id", "true_m", "range_m"])
    cal = calibrate_static(frame)
    b = cal.biases
    link = b.link_correction(frame["tag_id"].to_numpy(), frame["anchor_id"].to_numpy())
    truth = frame["anchor_id"].map(anchor_delay) + frame["tag_id"].map(tag_delay)
    assert np.abs(link - truth.to_numpy()).max() < 0.01
    assert cal.rms_m == pytest.approx(0.02, rel=0.2)


def test_one_offset_per_channel_without_ids_and_nlos_left_out() -> None:
    rng = np.random.default_rng(1)
    rows = []
    for ch, bias in ((2, 0.3), (3, 0.1)):
        rows += [(ch, True, 5.0, 5.0 + bias + e) for e in rng.normal(0, 0.03, 300)]
        rows += [(ch, False, 5.0, 6.5) for _ in range(100)]
    frame = pd.DataFrame(rows, columns=["channel", "los", "true_m", "range_m"])
    cal = calibrate_static(frame)
    b = cal.biases
    np.testing.assert_allclose(b.channel, [2, 3])
    np.testing.assert_allclose(b.bias, [0.3, 0.1], atol=0.01)
    assert np.isnan(b.anchor).all() and np.isnan(b.tag).all()
    assert any("NLOS" in n for n in cal.notes)
    with pytest.raises(DatasetError, match="true_m"):
        calibrate_static(frame.drop(columns="true_m"))


def test_bad_values_are_named_and_what_is_left_out_or_pooled_is_said() -> None:
    with pytest.raises(
        DatasetError, match=r"^static\.csv: column 'true_m' must be float64; bad value \['abc'\]"
    ):
        calibrate_static(pd.DataFrame({"range_m": [3.1, 3.2], "true_m": ["3.0", "abc"]}), source="static.csv")
    frame = pd.DataFrame(
        {
            "environment": ["Indoor"] * 20 + ["Outdoor"] * 20,
            "true_m": 3.0,
            "range_m": np.r_[np.full(20, 3.2), np.full(19, 3.1), [np.nan]],
        }
    )
    cal = calibrate_static(frame, source="static.csv")
    assert any("several environments pooled (Indoor, Outdoor)" in n for n in cal.notes)
    assert any(n.startswith("1 ranges left out") for n in cal.notes)


def test_an_offset_over_several_distances_is_known_to_their_spread() -> None:
    # Each distance reads its own level (multipath, geometry): hundreds of ranges there are one sample of
    # the offset, not hundreds.
    rng = np.random.default_rng(4)
    levels = {3.0: 0.10, 5.0: 0.30, 8.0: 0.05, 12.0: 0.25}
    frame = pd.concat(
        pd.DataFrame({"true_m": d, "range_m": d + v + rng.normal(0.0, 0.01, 300)}) for d, v in levels.items()
    )
    cal = calibrate_static(frame, source="static.csv")
    want = np.std(list(levels.values()), ddof=1) / 2.0
    assert cal.biases.sigma[0] == pytest.approx(want, rel=0.1)
