"""Flight bundle adjustment: anchors and delays with the tags' places, priors, and what stays undetermined."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from uwbswarm.calibration import calibrate_flight
from uwbswarm.errors import ConfigError
from uwbswarm.io.tables import Anchors, RangeTable

BOX = np.array(
    [[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0], [0, 0, 7.9], [18, 0, 7.9], [18, 12, 7.9], [0, 12, 7.9]],
    dtype=float,
)
#: Recoveries are checked at 4 reported sigmas.
SIGMAS = 4.0


def flight(seed: int, noise: float, outliers: float = 0.0) -> tuple[np.ndarray, np.ndarray, pd.DataFrame]:
    """True anchors (z of A1-A3 raised), per-anchor-and-channel delays, and a range table (2 channels)."""
    rng = np.random.default_rng(seed)
    true = BOX.copy()
    true[:3, 2] += np.array([0.6, 0.9, 0.4])
    delays = rng.uniform(0.05, 0.35, (8, 2))
    places = rng.uniform([1, 1, 1], [17, 11, 7], (40, 3, 2, 3))  # epoch, tag, channel
    rows = []
    for n in range(40):
        for k in range(3):
            for c in range(2):
                d = np.linalg.norm(places[n, k, c] - true, axis=1) + delays[:, c]
                d = d + rng.normal(0, noise, 8)
                bad = rng.random(8) < outliers
                d[bad] += rng.uniform(0.5, 2.0, int(bad.sum()))
                rows += [(n, k + 1, m + 1, c + 2, d[m]) for m in range(8)]
    table = pd.DataFrame(rows, columns=["epoch", "tag_id", "anchor_id", "channel", "range_m"])
    return true, delays, table


def test_floor_heights_and_delays_are_recovered() -> None:
    true, delays, table = flight(seed=1, noise=0.03, outliers=0.05)
    surveyed = Anchors(np.arange(1, 9), BOX)
    cal = calibrate_flight(surveyed, RangeTable.from_frame(table), prior_sigma=1.0)
    sig = np.sqrt(np.diagonal(cal.anchor_covariance, axis1=1, axis2=2))
    assert cal.anchor_determined.all()
    assert (np.abs(cal.anchors - true) <= SIGMAS * sig + 1e-9).all()
    # Ranges measure the sums of anchor and tag delays (tags here have none).
    sums = cal.anchor_delays[:, None] + cal.tag_delays[None]  # (anchor, tag, channel)
    sd = np.hypot(cal.anchor_delay_sigma[:, None], cal.tag_delay_sigma[None])
    assert (np.abs(sums - delays[:, None]) <= SIGMAS * sd).all()
    assert 0.02 < cal.sigma < 0.05
    biases = cal.biases()
    assert biases.has_channels and len(biases.bias) == (8 + 3) * 2
    frame = cal.anchors_frame()
    assert {"sigma_x", "sigma_y", "sigma_z", "moved_m"} <= set(frame.columns)


def test_what_the_flight_does_not_determine_stays_at_the_survey() -> None:
    _, _, table = flight(seed=2, noise=0.05)
    table = table[table["anchor_id"] != 4]  # anchor 4 never heard
    other = pd.DataFrame({"epoch": [0], "tag_id": [1], "anchor_id": [4], "channel": [2], "range_m": [9.0]})
    table = pd.concat([table, other], ignore_index=True)  # ... but once: far too little to place it
    surveyed = Anchors(np.arange(1, 9), BOX)
    cal = calibrate_flight(surveyed, RangeTable.from_frame(table), prior_sigma=0.5)
    assert not cal.anchor_determined[3].any()
    np.testing.assert_allclose(cal.anchors[3], BOX[3])
    assert any("kept" in note and "4." in note for note in cal.notes)


def test_fixed_anchors_and_options() -> None:
    _, _, table = flight(seed=3, noise=0.05)
    surveyed = Anchors(np.arange(1, 9), BOX)
    ranges = RangeTable.from_frame(table)
    cal = calibrate_flight(surveyed, ranges, anchor_axes="", delays=False)
    np.testing.assert_allclose(cal.anchors, BOX)
    assert (cal.anchor_delays == 0).all()
    z_only = calibrate_flight(surveyed, ranges, anchor_axes="z")
    np.testing.assert_allclose(z_only.anchors[:, :2], BOX[:, :2])
    with pytest.raises(ConfigError, match="anchor-axes"):
        calibrate_flight(surveyed, ranges, anchor_axes="xw")
    with pytest.raises(ConfigError, match="prior-sigma"):
        calibrate_flight(surveyed, ranges, prior_sigma=0.0)


def test_ranges_at_their_own_times_use_knots() -> None:
    rng = np.random.default_rng(4)
    true = BOX.copy()
    true[1, 2] += 0.7
    rows = []
    for j in range(40):  # the tag hovers 1 s at each of 40 places; each link ranges at 8 Hz, staggered
        p = rng.uniform([1, 1, 1], [17, 11, 7])
        for m in range(8):
            for i in range(8):
                t = j + (i + m / 8.0) / 8.0
                rows.append((t, 1, m + 1, float(np.linalg.norm(p - true[m])) + 0.1 + rng.normal(0, 0.03)))
    table = RangeTable.from_frame(pd.DataFrame(rows, columns=["t", "tag_id", "anchor_id", "range_m"]))
    cal = calibrate_flight(Anchors(np.arange(1, 9), BOX), table, knot_period=1.0)
    assert cal.n_places == 40 and cal.channels is None
    sig = np.sqrt(np.diagonal(cal.anchor_covariance, axis1=1, axis2=2))
    assert abs(cal.anchors[1, 2] - true[1, 2]) <= SIGMAS * sig[1, 2]
    default = calibrate_flight(Anchors(np.arange(1, 9), BOX), table)
    assert any("knot" in note for note in default.notes)
