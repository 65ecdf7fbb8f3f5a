"""Anchors and delays jointly with the tags' positions from flight data: a sparse bundle adjustment.

Flights measure each anchor from many places, so the ranges say where the anchors are and what every radio
adds, as long as the tags' positions are estimated with them. The unknowns are one position x_g per
*place* g (an epoch and tag, and a channel unless ``share_channels``; with times instead of epochs, one
place per tag and knot of ``knot_period`` seconds, in which the tag is taken as still), a correction
Delta_m to each surveyed anchor, and a delay per anchor and per tag (per channel when the ranges have
channels). A range of tag k at place g to anchor m on channel c is modelled as::

    r = |x_g - (a_m + Delta_m)| + b_mc + t_kc + e,    e ~ N(0, sigma²)

and the cost, minimised by iteratively reweighted least squares (``scipy.optimize.least_squares`` with a
sparse Jacobian on the weighted residuals; the Cauchy weights 1 / (1 + (e / 2.385 sigma)²) on the ranges,
starting from the ranges the per-epoch robust solver kept, so that NLOS and stale ranges do not drag the
scene), is::

    sum_ranges w (e / sigma)²  +  sum_m |Delta_m / prior_sigma|²  +  sum_(b, t) (delay / delay_sigma)²

The priors fix the gauge (the ranges alone leave a rigid motion of the whole scene free) and keep what the
data do not determine at its stated value. After the solve, the posterior standard deviation of each anchor
coordinate and delay is compared with its prior's: where the data shrink it by less than half
(:data:`DETERMINED_RATIO`), the parameter is reported as not determined, put back at its prior and the solve
repeated without it (so is an anchor moved, or a delay set, beyond its prior's 0.1 % bound: a conflict
between the survey and the model, which the notes report). For the anchors the rigid motions of the whole
scene are first projected out of the covariance: no range sees them, so the survey's prior sets the frame,
and the data are judged on the shape of the layout they determine. Only the sums b_mc + t_kc are measured by
a range; their split between anchors and tags is the prior's (equal), which the bias table reproduces exactly
when both rows are applied. The MAD noise scale is taken from the per-epoch robust fixes' residuals and again
after every pass, each residual studentised by its leverage on its place (the solve itself, and the profile
below, are in :mod:`uwbswarm.calibration.bundle`).

The covariance of the anchors and delays is the inverse of the Schur complement of the places in the
Gauss-Newton information (every place is marginalised out).

A linearisation can call a level of delays determined that the data do not determine: the level of a
tag's ranges (t_kc + the mean of its anchors' b_mc) trades against the places' heights, and to anchors in
one plane from a tag in that plane only to second order (sqrt(rho² + h²) = rho + h² / (2 rho): a lower
level is paid for by heights off the plane, one-sidedly), so at h = 0 the Jacobian says the level is known
to centimetres while the fit sits at 0 with the truth 0.4 m away. Each round therefore also takes the
profile of every tag's level (:func:`_profile_sigma`: the level moved, every place refitted alone) and
holds the sigma it implies against the same DETERMINED_RATIO; a level that fails is kept at the prior
(the tag's delay first, then its anchors' delays if the level still moves through them alone), and said.
The profile alone does not catch one case: with one place per few ranges, the places are incidental
parameters and the maximum of the likelihood itself can prefer heights off the plane over the true level
(each free height absorbs noise), so the profile rises towards the truth. A level the profile calls
determined is therefore also refitted with the tag's places held in the anchors' plane
(:func:`uwbswarm.calibration.bundle._in_plane_level`); if they fit as well (a likelihood-ratio test at
IN_PLANE_ALPHA, one degree per place) at a level outside the interval reported, the data do not tell the
two apart and the level is kept at the prior. On the TIERS plate with a tag in its plane and a 0.2 m bias,
the level was called determined, wrongly, in 22 % of runs; now in none (``benchmarks/bench_calibration.py``,
section 4).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy.stats import chi2, norm

from uwbswarm.arrays import BoolArray, FloatArray, IntArray
from uwbswarm.calibration.bundle import (
    IN_PLANE_ALPHA,
    PROFILE_Z,
    _adjust,
    _in_plane_level,
    _Problem,
    _profile_sigma,
    _Solution,
)
from uwbswarm.errors import ConfigError, DatasetError
from uwbswarm.estimate import position_columns
from uwbswarm.io.tables import check_link_period

if TYPE_CHECKING:
    import pandas as pd

    from uwbswarm.io.biases import RangeBiases
    from uwbswarm.io.tables import Anchors, RangeTable

log = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_PRIOR_SIGMA_M",
    "DETERMINED_RATIO",
    "FlightCalibration",
    "calibrate_flight",
]

#: Prior standard deviation of each surveyed anchor coordinate, m: positions laid out by tape or plan on
#: a site of tens of metres are good to decimetres, and a mast or a floor mark can be off by a metre; the
#: data move an anchor further whenever they determine it.
DEFAULT_PRIOR_SIGMA_M = 0.5
#: Prior standard deviation of one radio's delay, m (the biases of uncalibrated DW1000-class modules).
DELAY_PRIOR_SIGMA_M = 0.3
#: A parameter counts as determined when its posterior sigma is at most this share of its prior's (the data
#: carry at least three times the prior's information about it).
DETERMINED_RATIO = 0.5
#: Fewest ranges of a place for it to take part (a position has 3 unknowns; one more checks them).
MIN_PLACE_RANGES = 4
#: Level at which an anchor's move or a delay contradicts its prior (chi-square with one degree per free
#: coordinate; two-sided normal for a delay).
CONFLICT_LEVEL = 1e-3
#: Level at which the two halves of a flight disagree on what it calibrates (:func:`_halves_repeat`): what
#: the whole flight determines, each half must repeat; the level of a conflict with the survey.
REPEAT_LEVEL = CONFLICT_LEVEL
#: Fewest places in each half of a flight for the halves to be compared (each must place every anchor it
#: moves: tens of places, as a three-coordinate correction needs).
MIN_HALF_PLACES = 50
#: Most solve rounds (each leaves out what the previous one could not determine).
ROUNDS = 4
#: Longest range accepted, m (the rated 500 m of the modules, as the solve pipeline's default).
MAX_RANGE_M = 500.0


@dataclass(frozen=True, slots=True)
class FlightCalibration:
    """What :func:`calibrate_flight` returns.

    Attributes
    ----------
    anchor_ids : (M,) int64
    anchors : (M, 3) float64, m
        Calibrated positions (the surveyed ones where not determined).
    surveyed : (M, 3) float64, m
    anchor_covariance : (M, 3, 3) float64, m²
        Posterior covariance (the prior's where not determined).
    anchor_determined : (M, 3) bool
    channels : (C,) int64 or None
        The channels of the delays (None: the ranges had no channel column).
    tag_ids : (K,) int64
    anchor_delays, anchor_delay_sigma : (M, C) float64, m
    tag_delays, tag_delay_sigma : (K, C) float64, m
    delay_determined : (M + K, C) bool
        Anchors first, then tags.
    delay_covariance : ((M + K) C, (M + K) C) float64, m²
        Covariance of all the delays in the order of ``delay_determined`` flattened (the prior's, with no
        correlation, for the delays not determined). Only the sums b_mc + t_kc are measured: their sigma
        is sqrt(u C u) for the 0/1 weights u of the two delays, far below sqrt(sigma_b² + sigma_t²).
    sigma : float, m
        Range noise estimated from the residuals.
    n_ranges, n_places : int
        Ranges and places in the adjustment.
    rms_m : float
        RMS of the inlier residuals (|e| < 3 sigma).
    notes : list of str
    """

    anchor_ids: IntArray
    anchors: FloatArray
    surveyed: FloatArray
    anchor_covariance: FloatArray
    anchor_determined: BoolArray
    channels: IntArray | None
    tag_ids: IntArray
    anchor_delays: FloatArray
    anchor_delay_sigma: FloatArray
    tag_delays: FloatArray
    tag_delay_sigma: FloatArray
    delay_determined: BoolArray
    sigma: float
    n_ranges: int
    n_places: int
    rms_m: float
    notes: list[str] = field(default_factory=list)
    delay_covariance: FloatArray = field(default_factory=lambda: np.zeros((0, 0)))

    def anchors_frame(self) -> pd.DataFrame:
        """anchor_id, x, y, z, sigma_x, sigma_y, sigma_z (m), cov_xy, cov_xz, cov_yz (m²), moved_m.

        A coordinate the flight did not determine is the survey's, and its sigma (and the covariances it
        takes part in) are left empty: the calibration knows nothing of it beyond the survey, so ``solve``
        uses it as it would the survey (the prior's sigma was an assumption of the fit, not a measurement)."""
        import pandas as pd

        columns = position_columns(self.anchors, self.anchor_covariance)
        kept = ~self.anchor_determined
        for i, axis in enumerate("xyz"):
            columns[f"sigma_{axis}"] = np.where(kept[:, i], np.nan, columns[f"sigma_{axis}"])
        for (i, j), name in (((0, 1), "cov_xy"), ((0, 2), "cov_xz"), ((1, 2), "cov_yz")):
            columns[name] = np.where(kept[:, i] | kept[:, j], np.nan, columns[name])
        return pd.DataFrame(
            {
                "anchor_id": self.anchor_ids,
                **columns,
                "moved_m": np.linalg.norm(self.anchors - self.surveyed, axis=1),
            }
        )

    def biases(self) -> RangeBiases:
        """The delays as a bias table: one row per anchor and channel, one per tag and channel."""
        from uwbswarm.io.biases import RangeBiases

        m, k = len(self.anchor_ids), len(self.tag_ids)
        chans = np.array([np.nan]) if self.channels is None else self.channels.astype(np.float64)
        c = len(chans)
        nan_m, nan_k = np.full(m * c, np.nan), np.full(k * c, np.nan)
        return RangeBiases(
            np.r_[np.repeat(self.anchor_ids.astype(np.float64), c), nan_k],
            np.r_[nan_m, np.repeat(self.tag_ids.astype(np.float64), c)],
            np.r_[np.tile(chans, m), np.tile(chans, k)],
            np.r_[self.anchor_delays.reshape(-1), self.tag_delays.reshape(-1)],
            np.r_[self.anchor_delay_sigma.reshape(-1), self.tag_delay_sigma.reshape(-1)],
            self.delay_determined.reshape(-1).astype(bool),
        )


def _places(
    frame: pd.DataFrame,
    key: str,
    share_channels: bool,
    knot_period: float | None,
    notes: list[str],
    source: str,
) -> IntArray:
    """Place index of every row: (run, key or knot, tag[, channel])."""
    cols: list[IntArray] = []
    if "run" in frame.columns:
        cols.append(np.unique(frame["run"].to_numpy(), return_inverse=True)[1].astype(np.int64))
    if key == "epoch":
        cols.append(frame["epoch"].to_numpy(np.int64))
    else:
        t = frame["t"].to_numpy(np.float64)
        period = knot_period
        if period is None:
            period = _link_period(frame)
            check_link_period(period, source, "--knot-period")
            notes.append(
                f"ranges at their own times: one place per tag and knot of {period * 1e3:.0f} ms (one median "
                "link period, in which the tag is taken as still); --knot-period overrides"
            )
        cols.append(np.floor((t - t.min()) / period).astype(np.int64))
    cols.append(frame["tag_id"].to_numpy(np.int64))
    if "channel" in frame.columns and not share_channels:
        cols.append(frame["channel"].to_numpy(np.int64))
    stacked = np.stack(cols, axis=1)
    return np.unique(stacked, axis=0, return_inverse=True)[1].reshape(-1).astype(np.int64)


def _link_period(frame: pd.DataFrame) -> float:
    from uwbswarm.solvers.window import median_link_period

    keys = ["tag_id", "anchor_id"] + (["channel"] if "channel" in frame.columns else [])
    link = frame.groupby(keys, sort=False).ngroup().to_numpy(np.int64)
    period = median_link_period(frame["t"].to_numpy(np.float64), link)
    if period is None:
        raise DatasetError("ranges: no link has two ranges; give --knot-period")
    return period


def _start(anchors: FloatArray, p: _Problem) -> tuple[FloatArray, BoolArray]:
    """(G, 3) start of every place by the per-epoch default solver on its ranges (NaN where it fails), and
    (R,) whether it kept each range."""
    from uwbswarm.solvers import solve

    m = len(anchors)
    dense = np.full((p.n_places, m), np.nan)
    dense[p.place, p.anchor] = p.r
    fix = solve(anchors, dense, method="auto")
    used = np.asarray(fix.used, dtype=bool)[p.place, p.anchor]
    return np.asarray(fix.positions, dtype=np.float64), used


def calibrate_flight(
    anchors: Anchors,
    ranges: RangeTable,
    *,
    prior_sigma: float = DEFAULT_PRIOR_SIGMA_M,
    delay_sigma: float = DELAY_PRIOR_SIGMA_M,
    share_channels: bool = False,
    knot_period: float | None = None,
    anchor_axes: str = "xyz",
    fixed_anchors: Sequence[int] = (),
    delays: bool = True,
    source: str = "ranges",
) -> FlightCalibration:
    """Anchor corrections and per-channel delays from flight ranges (see the module docstring).

    Parameters
    ----------
    anchors : Anchors
        The surveyed positions (the prior).
    ranges : RangeTable
        t and/or epoch, tag_id, anchor_id, range_m [, channel, run].
    prior_sigma : float, m
        Prior standard deviation of each surveyed coordinate.
    delay_sigma : float, m
        Prior standard deviation of each delay.
    share_channels : bool
        The channels of one epoch and tag were measured at one place (one position for all of them).
    knot_period : float, s, optional
        With times: the length of a place (default one median link period).
    anchor_axes : str
        The anchor coordinates that may move: ``"xyz"`` (default), ``"z"`` (heights only, when the
        horizontal survey is trusted), ``""`` (anchors fixed at the survey).
    fixed_anchors : sequence of int
        Ids of anchors kept at the survey whatever the axes (e.g. the ones that fix the frame).
    delays : bool
        Estimate the delays (default); without, the ranges are taken as unbiased.
    source : str
        Name of the ranges in messages.

    Returns
    -------
    FlightCalibration
    """
    if not (np.isfinite(prior_sigma) and prior_sigma > 0):
        raise ConfigError(f"--prior-sigma must be a finite number of metres > 0; got {prior_sigma}")
    if not (np.isfinite(delay_sigma) and delay_sigma > 0):
        raise ConfigError(f"delay_sigma must be a finite number of metres > 0; got {delay_sigma}")
    if knot_period is not None and not (np.isfinite(knot_period) and knot_period > 0):
        raise ConfigError(f"--knot-period must be positive (s); got {knot_period}")
    notes: list[str] = []
    frame = ranges.frame
    unknown = np.setdiff1d(frame["anchor_id"].to_numpy(np.int64), anchors.ids)
    if len(unknown):
        raise DatasetError(f"{source}: anchor_id {unknown.tolist()} not in the anchors table")
    r_all = frame["range_m"].to_numpy(np.float64)
    ok = np.isfinite(r_all) & (r_all > 0) & (r_all < MAX_RANGE_M)
    frame = frame[ok].reset_index(drop=True)
    if len(frame) == 0:
        raise DatasetError(f"{source}: no valid range")
    key = "epoch" if "epoch" in frame.columns else "t"
    place = _places(frame, key, share_channels, knot_period, notes, source)
    order = np.argsort(anchors.ids)
    anchor = order[np.searchsorted(anchors.ids[order], frame["anchor_id"].to_numpy(np.int64))]
    tag_ids, tag = np.unique(frame["tag_id"].to_numpy(np.int64), return_inverse=True)
    channels = None
    chan = np.zeros(len(frame), np.int64)
    if "channel" in frame.columns:
        channels, chan = np.unique(frame["channel"].to_numpy(np.int64), return_inverse=True)
    n_c = 1 if channels is None else len(channels)
    m, k = len(anchors.ids), len(tag_ids)
    # Places with too few ranges cannot be placed; they are left out with their ranges.
    counts = np.bincount(place)
    keep = counts[place] >= MIN_PLACE_RANGES
    left_out = int((~keep).sum())
    if left_out:
        notes.append(f"{left_out} ranges of places with fewer than {MIN_PLACE_RANGES} ranges left out")
    place = np.unique(place[keep], return_inverse=True)[1].reshape(-1).astype(np.int64)
    prob = _Problem(
        place,
        anchor[keep].astype(np.int64),
        (anchor[keep] * n_c + chan[keep]).astype(np.int64),
        (tag.reshape(-1)[keep] * n_c + chan[keep]).astype(np.int64),
        frame["range_m"].to_numpy(np.float64)[keep],
        int(place.max()) + 1 if len(place) else 0,
    )
    x0, kept = _start(anchors.positions, prob)
    good = np.asarray(np.isfinite(x0).all(axis=1), dtype=bool)
    if not good.all():
        notes.append(f"{int((~good).sum())} places without a start fix left out")
        prob, rows = prob.places_subset(good)
        x0 = x0[good]
        kept = kept[rows]
    if prob.n_places == 0:
        raise DatasetError(f"{source}: no place has {MIN_PLACE_RANGES} ranges and a start fix")
    if set(anchor_axes) - set("xyz"):
        raise ConfigError(f"--anchor-axes must be letters of 'xyz'; got {anchor_axes!r}")
    free_anchor = np.zeros((m, 3), bool)
    free_anchor[:, ["xyz".index(c) for c in sorted(set(anchor_axes))]] = True
    unknown_fixed = np.setdiff1d(np.asarray(fixed_anchors, dtype=np.int64), anchors.ids)
    if len(unknown_fixed):
        raise ConfigError(f"fixed anchors {unknown_fixed.tolist()} are not in the anchors table")
    free_anchor[np.isin(anchors.ids, np.asarray(fixed_anchors, dtype=np.int64))] = False
    free_delay = np.full((m + k) * n_c, delays, dtype=bool)
    levels, members = _levels(prob, m, k, n_c)
    flat_levels: set[int] = set()
    conflicts_a = np.zeros(m, bool)
    conflicts_d = 0
    unsure_a = np.zeros((m, 3), bool)
    unsure_d = 0
    settled = False
    for _round in range(ROUNDS):
        solved_free = free_delay.copy()
        sol = _adjust(
            anchors.positions,
            prob,
            x0,
            kept,
            m,
            k,
            n_c,
            prior_sigma,
            delay_sigma,
            free_anchor,
            free_delay,
        )
        a_sig = np.zeros((m, 3))
        a_sig[free_anchor] = _shape_sigma(sol.cov_free, sol.anchors, free_anchor)
        weak_a = free_anchor & (a_sig > DETERMINED_RATIO * prior_sigma)
        weak_d = free_delay & (sol.delay_sigma > DETERMINED_RATIO * delay_sigma)
        # A move the prior rules out (beyond its 0.1 % bound) is a conflict between the survey and the
        # model (static anchors, steady delays), not a calibration: kept at the survey, and said.
        moved = np.sum(np.where(free_anchor, sol.anchors - anchors.positions, 0.0) ** 2, axis=1)
        limit_a = chi2.ppf(1.0 - CONFLICT_LEVEL, np.maximum(free_anchor.sum(axis=1), 1)) * prior_sigma**2
        clash_a = free_anchor.any(axis=1) & (moved > limit_a)
        clash_d = free_delay & (np.abs(sol.delays) > norm.isf(CONFLICT_LEVEL / 2) * delay_sigma)
        conflicts_a |= clash_a
        conflicts_d += int(clash_d.sum())
        unsure_a |= weak_a & ~clash_a[:, None]
        unsure_d += int((weak_d & ~clash_d).sum())
        weak_a |= clash_a[:, None] & free_anchor
        weak_d |= clash_d
        if not (weak_a.any() or weak_d.any()):
            # The levels' profiles last (each refits every place several times): only for a round that
            # would settle.
            flat_d = _flat_levels(sol, prob, m, n_c, levels, members, free_delay, delay_sigma, flat_levels)
            unsure_d += int(flat_d.sum())
            weak_d |= flat_d
        if not (weak_a.any() or weak_d.any()):
            settled = True
            break
        free_anchor &= ~weak_a
        free_delay &= ~weak_d
        x0 = sol.places
    # What the whole flight determines must be what each half of it says too: a model the data do not
    # follow (angle-dependent antenna delays, multipath) is fitted as well by bending a weak layout and
    # trading delays against it, differently in each half. Then the layout is kept at the survey, and the
    # delays alone are tested again.
    sizes, sigmas = (m, k, n_c), (prior_sigma, delay_sigma)
    repeats, by = _halves_repeat(anchors.positions, prob, x0, kept, sizes, sigmas, free_anchor, free_delay)
    anchors_failed = not repeats and free_anchor.any()
    if anchors_failed:
        moved_ids = anchors.ids[free_anchor.any(axis=1)]
        apart = [
            f"{int(i)} {d:.2f} m"
            for i, d in zip(anchors.ids, by, strict=True)
            if i in moved_ids and d >= 0.005
        ]
        # (Anchors that moved under 5 mm between the halves are not the misfit: their delays are.)
        how = (
            f"they put anchors {', '.join(apart)} apart in the layout's shape, beyond their sigmas"
            if apart
            else "their delays differ beyond their sigmas"
        )
        notes.append(
            f"the two halves of the flight do not repeat its anchors and delays ({how}): the anchors are "
            "kept at the survey"
        )
        free_anchor[:] = False
        settled = False
        repeats = _halves_repeat(anchors.positions, prob, x0, kept, sizes, sigmas, free_anchor, free_delay)[0]
    if not repeats:
        either = " either" if anchors_failed else ""
        notes.append(f"the two halves of the flight do not repeat its delays{either}: they are kept at 0")
        free_delay[:] = False
        settled = False
    if not settled:
        # The last round left parameters out: solved once more without them, so that what is reported as
        # kept at the prior is at the prior.
        solved_free = free_delay.copy()
        sol = _adjust(
            anchors.positions, prob, x0, kept, m, k, n_c, prior_sigma, delay_sigma, free_anchor, free_delay
        )
    asked = np.zeros((m, 3), bool)
    asked[:, ["xyz".index(c) for c in sorted(set(anchor_axes))]] = True
    asked[np.isin(anchors.ids, np.asarray(fixed_anchors, dtype=np.int64))] = False
    if (asked & unsure_a).any():
        names = "xyz"
        listed = ", ".join(
            f"{int(anchors.ids[i])}.{names[j]}" for i, j in zip(*np.nonzero(asked & unsure_a), strict=True)
        )
        notes.append(
            f"not determined by the flight (posterior sigma above {DETERMINED_RATIO:g} x the prior's), kept "
            f"at the survey: anchor coordinates {listed}"
        )
    if conflicts_a.any():
        notes.append(
            "the flight contradicts the survey of anchors "
            + ", ".join(str(int(i)) for i in anchors.ids[conflicts_a])
            + f" beyond the prior's 0.1 % bound ({prior_sigma:g} m per coordinate): kept at the survey; "
            "check the survey, or give a wider --prior-sigma"
        )
    if conflicts_d:
        notes.append(f"{conflicts_d} delays beyond the prior's 0.1 % bound: kept at 0")
    if delays and unsure_d:
        notes.append(f"{unsure_d} delays not determined by the flight: kept at 0")
    if flat_levels:
        names_l = []
        for i in sorted(flat_levels):
            tag_delay = members[i][0] - m * n_c
            ch = "" if channels is None else f" channel {int(channels[tag_delay % n_c])}"
            names_l.append(f"tag {int(tag_ids[tag_delay // n_c])}{ch}")
        notes.append(
            "the flight does not determine the level of the delays of "
            + ", ".join(names_l)
            + ": held off its estimate by its 95 % sigma, the ranges are refitted about as well (the places' "
            "heights trade against it: tags near the anchors' plane, or a level the fit could not settle); "
            "its delays are kept at the prior"
        )
    notes.append(
        "a range measures the sum of its anchor's and its tag's delay; their split is the prior's (equal), "
        "and the bias table applies both rows"
    )
    moved = np.linalg.norm(sol.anchors - anchors.positions, axis=1)
    notes.append(
        "anchors moved from the survey by "
        + ", ".join(f"{int(i)}: {d:.2f} m" for i, d in zip(anchors.ids, moved, strict=True))
    )
    cov_a = sol.cov_anchor.copy()
    for i, j in zip(*np.nonzero(~free_anchor), strict=True):
        cov_a[i, j, :] = 0.0
        cov_a[i, :, j] = 0.0
        cov_a[i, j, j] = prior_sigma**2
    d_sig = np.where(free_delay, sol.delay_sigma, delay_sigma)
    dvec = sol.delays
    cov_d = np.diag(np.full(len(free_delay), delay_sigma**2))
    cov_d[np.ix_(solved_free, solved_free)] = sol.delay_cov
    return FlightCalibration(
        anchors.ids.copy(),
        sol.anchors,
        anchors.positions.copy(),
        cov_a,
        free_anchor,
        channels,
        tag_ids.astype(np.int64),
        dvec[: m * n_c].reshape(m, n_c),
        d_sig[: m * n_c].reshape(m, n_c),
        dvec[m * n_c :].reshape(k, n_c),
        d_sig[m * n_c :].reshape(k, n_c),
        free_delay.reshape(m + k, n_c),
        sol.sigma,
        len(prob.r),
        prob.n_places,
        sol.rms,
        notes,
        cov_d,
    )


def _halves_repeat(
    surveyed: FloatArray,
    prob: _Problem,
    x0: FloatArray,
    kept: BoolArray,
    sizes: tuple[int, int, int],
    sigmas: tuple[float, float],
    free_anchor: BoolArray,
    free_delay: BoolArray,
) -> tuple[bool, FloatArray]:
    """Whether the first and the last half of the places (in time), each adjusted alone, give the same
    free anchor coordinates and delays within their sigmas, and how far apart they put each anchor (M,) m.

    The two halves' parameters differ by v with covariance C1 + C2, tested as one chi-square with a degree
    per dimension of that covariance, at :data:`REPEAT_LEVEL`; the anchors are judged on the layout's shape
    (rigid motions of the whole layout projected out, as the determination is: the survey's prior alone
    sets where the layout lies). Anchors and delays are tested together: over a weak layout they trade
    against each other, which neither shows alone. Both halves share the priors, which pull them together:
    the test errs towards keeping a calibration. With fewer than :data:`MIN_HALF_PLACES` places a half it
    says they repeat."""
    m, k, n_c = sizes
    g = prob.n_places
    by = np.zeros(m)
    if not (free_anchor.any() or free_delay.any()) or g < 2 * MIN_HALF_PLACES:
        return True, by
    sols = []
    for half in (np.arange(g) < g // 2, np.arange(g) >= g // 2):
        sub, rows = prob.places_subset(half)
        sols.append(_adjust(surveyed, sub, x0[half], kept[rows], m, k, n_c, *sigmas, free_anchor, free_delay))
    n_a = int(free_anchor.sum())
    proj = np.eye(n_a + int(free_delay.sum()))
    if n_a:
        proj[:n_a, :n_a] = _shape_projector(surveyed, free_anchor)
    v = (
        proj
        @ np.r_[
            (sols[0].anchors - sols[1].anchors)[free_anchor], (sols[0].delays - sols[1].delays)[free_delay]
        ]
    )
    c = proj @ (sols[0].cov_all + sols[1].cov_all) @ proj.T
    dof = int(np.linalg.matrix_rank(c, tol=1e-12 * max(float(np.abs(c).max()), 1e-300)))
    stat = float(v @ np.linalg.pinv(c, rcond=1e-12) @ v)
    owner = np.nonzero(free_anchor)[0]  # the anchor of each free coordinate, in cov_all's order
    for a in np.unique(owner):
        by[a] = float(np.linalg.norm(v[:n_a][owner == a]))
    return dof == 0 or stat <= chi2.ppf(1.0 - REPEAT_LEVEL, dof), by


def _levels(p: _Problem, m: int, k: int, n_c: int) -> tuple[list[FloatArray], list[tuple[int, IntArray]]]:
    """The level of each tag's ranges on each channel: the mean over the anchors it ranges of
    b_mc + t_kc, as weights over the (M + K) C delays; and its members (the tag delay's index, the anchor
    delays' indices)."""
    levels: list[FloatArray] = []
    members: list[tuple[int, IntArray]] = []
    for tag_delay in np.unique(p.tag_delay):
        ad = np.unique(p.anchor_delay[p.tag_delay == tag_delay])
        u = np.zeros((m + k) * n_c)
        u[m * n_c + tag_delay] = 1.0
        u[ad] = 1.0 / len(ad)
        levels.append(u)
        members.append((int(m * n_c + tag_delay), ad.astype(np.int64)))
    return levels, members


def _flat_levels(
    sol: _Solution,
    p: _Problem,
    m: int,
    n_c: int,
    levels: list[FloatArray],
    members: list[tuple[int, IntArray]],
    free_delay: BoolArray,
    delay_sigma: float,
    flat: set[int],
) -> BoolArray:
    """Delays to keep at the prior because the level they set is not determined (D,) bool.

    A level's profile sigma (:func:`_profile_sigma`) is held against DETERMINED_RATIO times its prior
    sigma, as every single parameter's sigma is. Where it fails, the tag delay is kept at the prior first
    (another tag may pin the anchors' delays); where the level is still free through the anchors' delays
    alone, they are kept at the prior too. ``flat`` collects the levels found so (by index).
    """
    out = np.zeros(len(free_delay), bool)
    for i, (u_all, (tag, anchors)) in enumerate(zip(levels, members, strict=True)):
        u = u_all[free_delay]
        if not np.any(u != 0.0):
            continue
        limit = DETERMINED_RATIO * delay_sigma * float(np.linalg.norm(u_all))
        sigma = _profile_sigma(
            sol, p, p.anchor_delay, m * n_c + p.tag_delay, free_delay, u, delay_sigma, limit
        )
        if sigma <= limit:
            # The profile can rise on both sides of a wrong level (a tag in the anchors' plane): the
            # places held in the plane may fit as well at a level outside the interval reported for it.
            reported = float(np.sqrt(max(float(u @ sol.delay_cov @ u), 0.0)))
            reach = 2.0 * PROFILE_Z * max(limit, sigma)
            shift, lr, dof = _in_plane_level(sol, p, m * n_c + p.tag_delay == tag, m * n_c, reach)
            if abs(shift) <= PROFILE_Z * reported or lr > chi2.ppf(1.0 - IN_PLANE_ALPHA, dof):
                continue
        flat.add(i)
        if free_delay[tag]:
            out[tag] = True
        else:
            out[anchors[free_delay[anchors]]] = True
    return out


def _shape_projector(anchors: FloatArray, free: BoolArray) -> FloatArray:
    """(F, F) projection of the F free anchor coordinates (in their order) off the rigid motions of the
    whole scene: the survey's prior alone fixes the frame (a rigid motion changes no range), so the data
    are judged on the shape they determine."""
    c = anchors - anchors.mean(axis=0)
    gens = []
    for axis in np.eye(3):
        gens.append(np.broadcast_to(axis, anchors.shape))  # translations
        gens.append(np.cross(axis, c))  # small rotations about the centroid
    g = np.stack([v[free] for v in gens], axis=1)  # (F, 6)
    return np.asarray(np.eye(len(g)) - g @ np.linalg.pinv(g), dtype=np.float64)


def _shape_sigma(cov: FloatArray, anchors: FloatArray, free: BoolArray) -> FloatArray:
    """Posterior sigma of the free anchor coordinates in the shape they determine
    (:func:`_shape_projector`); ``cov`` (F, F) over the F free coordinates, in their order."""
    proj = _shape_projector(anchors, free)
    shape = proj @ cov @ proj.T
    return np.asarray(np.sqrt(np.clip(np.diag(shape), 0.0, None)), dtype=np.float64)
