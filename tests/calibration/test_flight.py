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


#: The TIERS platform: 4 responders on a 1 x 0.9 m plate, all at z = 0.21 m (one plane).
PLATE = np.array([[2.69, 2.4, 0.21], [3.75, 2.39, 0.21], [3.77, 3.29, 0.21], [2.7, 3.29, 0.21]])


def plate_flight(seed: int, z0: float | None, bias: float) -> tuple[RangeTable, float]:
    """A 17 s wander 0.3-2.9 m from the plate's centre at about z0 (None: in the plate's plane), each
    responder ranged every 26.5 ms with noise 0.1 m; every range carries ``bias`` plus a steady 0.03 m per
    responder. Returns the ranges and the truth of the level t + mean_m b_m."""
    rng = np.random.default_rng(seed)
    c = PLATE.mean(axis=0)
    offsets = rng.normal(0.0, 0.03, 4)
    rows = []
    for m in range(4):
        t = rng.uniform(0.0, 0.026) + np.arange(0.0, 17.0, 0.0265)
        ang, rad = 0.35 * t, 1.6 + 1.2 * np.sin(0.5 * t)
        z = (0.21 + 0.03 * np.sin(0.7 * t)) if z0 is None else z0 + 0.12 * np.sin(0.7 * t)
        p = np.stack([c[0] + rad * np.cos(ang), c[1] + rad * np.sin(ang), z], axis=1)
        r = np.linalg.norm(p - PLATE[m], axis=1) + bias + offsets[m] + rng.normal(0.0, 0.1, len(t))
        rows.append(pd.DataFrame({"t": t, "tag_id": 5, "anchor_id": m + 1, "range_m": r}))
    return RangeTable.from_frame(pd.concat(rows).sort_values("t")), bias + float(offsets.mean())


def level(cal: object) -> tuple[float, float]:
    """The level of the tag's delays (t + mean_m b_m) and its sigma from the delays' covariance."""
    u = np.r_[np.full(4, 0.25), 1.0]
    d = np.r_[cal.anchor_delays[:, 0], cal.tag_delays[:, 0]]  # type: ignore[attr-defined]
    return float(u @ d), float(np.sqrt(u @ cal.delay_covariance @ u))  # type: ignore[attr-defined]


def test_a_tag_in_the_anchors_plane_does_not_determine_its_delays() -> None:
    # Ranges from tags in the responders' plane grow with a tag's height only to second order
    # (sqrt(rho² + h²) = rho + h² / (2 rho)): a common bias is paid for by heights off the plane at no cost,
    # one-sidedly, where the linearisation at h = 0 says the level is known to centimetres. The old code
    # said "determined" at about 0 +- 0.05 m with the truth at 0.4 m.
    ranges, truth = plate_flight(seed=0, z0=None, bias=0.4)
    cal = calibrate_flight(Anchors(np.arange(1, 5), PLATE), ranges, anchor_axes="")
    assert not cal.delay_determined[:, 0].any()
    est, sigma = level(cal)
    assert abs(est - truth) < 1.96 * sigma
    assert any("does not determine the level" in note for note in cal.notes)


@pytest.mark.parametrize("seed", [1002, 1039])
def test_a_level_off_the_truth_that_the_plane_fits_as_well_is_not_determined(seed: int) -> None:
    # The seeds where the level's profile rose on both sides of a wrong level: the fit put the places
    # off the plane at a level 0.2 m low (every free height absorbs some noise) and called it determined
    # at -0.01 to -0.02 +- 0.05 m. The places held in the plane fit as well (likelihood ratio 346-372 on
    # 639 degrees of freedom) at the true level, so the data do not tell the two apart.
    ranges, truth = plate_flight(seed=seed, z0=None, bias=0.2)
    cal = calibrate_flight(Anchors(np.arange(1, 5), PLATE), ranges, anchor_axes="")
    assert not cal.delay_determined[:, 0].any()
    est, sigma = level(cal)
    assert abs(est - truth) < 1.96 * sigma


def test_the_delays_covariance_gives_the_sums_sigma() -> None:
    _, delays, table = flight(seed=1, noise=0.03, outliers=0.05)
    cal = calibrate_flight(Anchors(np.arange(1, 9), BOX), RangeTable.from_frame(table), prior_sigma=1.0)
    assert cal.delay_determined.all()  # a box of anchors: the profile test keeps every level
    assert not any("level" in note for note in cal.notes)
    n_c = 2
    cov = cal.delay_covariance
    assert cov.shape == ((8 + 3) * n_c,) * 2
    for m in range(8):
        for c in range(n_c):
            u = np.zeros(len(cov))
            u[m * n_c + c] = 1.0
            u[8 * n_c + 0 * n_c + c] = 1.0  # tag 1
            s = float(np.sqrt(u @ cov @ u))
            assert s < np.hypot(cal.anchor_delay_sigma[m, c], cal.tag_delay_sigma[0, c])
            assert abs(cal.anchor_delays[m, c] + cal.tag_delays[0, c] - delays[m, c]) <= SIGMAS * s


@pytest.mark.parametrize(("heard", "nlos_share"), [(5, 0.0), (5, 0.5), (4, 0.2)])
def test_the_noise_scale_counts_the_places_own_fit(heard: int, nlos_share: float) -> None:
    """Each place is fitted to its own ranges, which leaves its residuals smaller than the noise: with 5
    ranges per place (3 coordinates) the raw residuals read it at about 0.6 of the truth. Studentised by
    their leverage they read it within 20 % (the MAD of 900 residuals). With an NLOS range at some places,
    the leverage comes from the inliers: taken from the Cauchy weights, the bias the other ranges of the
    place take up from the NLOS one read as noise (0.08 m)."""
    rng = np.random.default_rng(6)
    places = rng.uniform([1, 1, 1], [17, 11, 7], (60, 3, 3))  # epoch, tag
    rows = []
    for n in range(60):
        for k in range(3):
            d = np.linalg.norm(places[n, k] - BOX, axis=1) + 0.1 + rng.normal(0, 0.05, 8)
            chosen = rng.choice(8, heard, replace=False)
            if rng.random() < nlos_share:
                d[chosen[0]] += rng.uniform(0.5, 1.5)
            rows += [(n, k + 1, m + 1, d[m]) for m in chosen]
    table = pd.DataFrame(rows, columns=["epoch", "tag_id", "anchor_id", "range_m"])
    cal = calibrate_flight(Anchors(np.arange(1, 9), BOX), RangeTable.from_frame(table), prior_sigma=0.5)
    assert 0.04 < cal.sigma < 0.06
