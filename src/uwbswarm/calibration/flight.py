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
after every pass, each residual studentised by its leverage on its place (:func:`_place_leverage`).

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
What it does not catch: with one place per few ranges, the places are incidental parameters and the
maximum of the likelihood itself can prefer heights off the plane over the true level (each free height
absorbs noise), so the profile rises towards the truth; it then reports the wrong level as determined.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares
from scipy.stats import chi2, norm

from uwbswarm.arrays import BoolArray, FloatArray, IntArray
from uwbswarm.errors import ConfigError, DatasetError
from uwbswarm.estimate import DEFAULT_SIGMA_M, position_columns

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
#: Where a level of delays is held for its profile: the two-sided 95 % point, the interval users read.
PROFILE_Z = 1.96
#: Steps of a level's profile out to PROFILE_Z times the sigma a determined level may have, each way (a
#: step of that sigma: a second well of the profile, as wide as a determined level's, is not missed).
PROFILE_STEPS = 2
#: Levenberg-Marquardt iterations of each place refitted alone for a level's profile (3 unknowns: a few
#: steps converge from a start inside the basin; the profile starts at the places and at their heights).
PLACE_ITERATIONS = 10
#: Most solve rounds (each leaves out what the previous one could not determine).
ROUNDS = 4
#: Cauchy constant in noise sigmas (95 % efficiency on Gaussian ranges).
CAUCHY_C = 2.385
#: Reweighting passes of the robust solve.
IRLS_PASSES = 6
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
        """anchor_id, x, y, z, sigma_x, sigma_y, sigma_z (m), cov_xy, cov_xz, cov_yz (m²), moved_m."""
        import pandas as pd

        return pd.DataFrame(
            {
                "anchor_id": self.anchor_ids,
                **position_columns(self.anchors, self.anchor_covariance),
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
        )


@dataclass(frozen=True, slots=True)
class _Problem:
    """The ranges as indices: place g, anchor m, delay columns of the anchor (m, c) and tag (k, c)."""

    place: IntArray
    anchor: IntArray
    anchor_delay: IntArray  # index into the (M * C) anchor delays
    tag_delay: IntArray  # index into the (K * C) tag delays
    r: FloatArray
    n_places: int


def _places(
    frame: pd.DataFrame, key: str, share_channels: bool, knot_period: float | None, notes: list[str]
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
    keys = ["tag_id", "anchor_id"] + (["channel"] if "channel" in frame.columns else [])
    dt = frame.sort_values("t").groupby(keys)["t"].diff().to_numpy(np.float64)
    dt = dt[np.isfinite(dt) & (dt > 0)]
    if len(dt) == 0:
        raise DatasetError("ranges: no link has two ranges; give --knot-period")
    return float(np.median(dt))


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
    if not (np.isfinite(prior_sigma) and prior_sigma > 0 and np.isfinite(delay_sigma) and delay_sigma > 0):
        raise ConfigError(
            f"--prior-sigma and the delay prior must be positive m; got {prior_sigma}, {delay_sigma}"
        )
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
    place = _places(frame, key, share_channels, knot_period, notes)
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
        rows = good[prob.place]
        new_index = np.cumsum(good) - 1
        prob = _Problem(
            new_index[prob.place[rows]].astype(np.int64),
            prob.anchor[rows],
            prob.anchor_delay[rows],
            prob.tag_delay[rows],
            prob.r[rows],
            int(good.sum()),
        )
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
            continue
        flat.add(i)
        if free_delay[tag]:
            out[tag] = True
        else:
            out[anchors[free_delay[anchors]]] = True
    return out


@dataclass(frozen=True, slots=True)
class _Solution:
    places: FloatArray
    cov_free: FloatArray  # (n_a, n_a) covariance of the free anchor coordinates
    anchors: FloatArray
    delays: FloatArray
    cov_anchor: FloatArray
    delay_sigma: FloatArray
    sigma: float
    rms: float
    delay_cov: FloatArray  # (n_d, n_d) covariance of the free delays
    weights: FloatArray  # (R,) the final whitening sqrt(w) / sigma of each range


def _adjust(
    surveyed: FloatArray,
    p: _Problem,
    x0: FloatArray,
    kept: BoolArray,
    m: int,
    k: int,
    n_c: int,
    prior_sigma: float,
    delay_sigma: float,
    free_anchor: BoolArray,
    free_delay: BoolArray,
) -> _Solution:
    """One robust bundle adjustment with the given free anchor coordinates and delays.

    Parameters: places (G * 3), then the free anchor corrections, then the free delays (anchors' then
    tags'). Residual rows: the ranges (weighted), then one prior row per free parameter.
    """
    g = p.n_places
    n_a = int(free_anchor.sum())
    n_d = int(free_delay.sum())
    a_index = np.full((m, 3), -1, np.int64)
    a_index[free_anchor] = 3 * g + np.arange(n_a)
    d_index = np.full(len(free_delay), -1, np.int64)
    d_index[free_delay] = 3 * g + n_a + np.arange(n_d)
    n_params = 3 * g + n_a + n_d
    n_m = len(p.r)
    ad = p.anchor_delay
    td = m * n_c + p.tag_delay
    prior_scale = np.r_[np.full(n_a, 1.0 / prior_sigma), np.full(n_d, 1.0 / delay_sigma)]

    def unpack(theta: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        x = theta[: 3 * g].reshape(g, 3)
        corr = np.zeros((m, 3))
        corr[free_anchor] = theta[3 * g : 3 * g + n_a]
        d = np.zeros(len(free_delay))
        d[free_delay] = theta[3 * g + n_a :]
        return x, surveyed + corr, d

    def ranges_residual(theta: FloatArray) -> tuple[FloatArray, FloatArray]:
        x, a, d = unpack(theta)
        diff = x[p.place] - a[p.anchor]
        dist = np.linalg.norm(diff, axis=1)
        return p.r - dist - d[ad] - d[td], diff / np.maximum(dist, 1e-9)[:, None]

    rows = np.arange(n_m)

    def jac_of(theta: FloatArray, w: FloatArray) -> sp.csr_matrix:
        _, u = ranges_residual(theta)
        r_i, c_i, v = [], [], []
        for j in range(3):
            r_i += [rows, rows]
            c_i += [3 * p.place + j, a_index[p.anchor, j]]
            v += [-u[:, j] * w, u[:, j] * w]
        for cols in (d_index[ad], d_index[td]):
            r_i.append(rows)
            c_i.append(cols)
            v.append(-w)
        rr, cc, vv = np.concatenate(r_i), np.concatenate(c_i), np.concatenate(v)
        ok = cc >= 0
        prior_rows = n_m + np.arange(n_a + n_d)
        return sp.csr_matrix(
            (
                np.r_[vv[ok], prior_scale],
                (np.r_[rr[ok], prior_rows], np.r_[cc[ok], 3 * g + np.arange(n_a + n_d)]),
            ),
            shape=(n_m + n_a + n_d, n_params),
        )

    theta = np.r_[x0.reshape(-1), np.zeros(n_a + n_d)]
    # Every pass weighs each range by the Cauchy weight of its residual (redescending: NLOS and stale
    # ranges of a metre get almost none), at the noise scale of the residuals (MAD), starting from the
    # per-epoch robust fixes (the ranges they left out get no weight at first).
    e0, u0 = ranges_residual(theta)
    start = kept.astype(np.float64)
    sigma = _mad_sigma((e0 / np.sqrt(1.0 - _place_leverage(u0, p.place, g, start)))[kept])
    w = np.where(kept, 1.0 / (1.0 + (e0 / (CAUCHY_C * sigma)) ** 2), 0.0)
    for _it in range(IRLS_PASSES):
        sw = np.sqrt(w) / sigma

        def fun(th: FloatArray, sw: FloatArray = sw) -> FloatArray:
            e, _ = ranges_residual(th)
            return np.asarray(np.r_[e * sw, th[3 * g :] * prior_scale], dtype=np.float64)

        def jac(th: FloatArray, sw: FloatArray = sw) -> sp.csr_matrix:
            return jac_of(th, sw)

        res = least_squares(fun, theta, jac=jac, method="trf", tr_solver="lsmr", x_scale="jac", max_nfev=50)
        theta = np.asarray(res.x, dtype=np.float64)
        e, u = ranges_residual(theta)
        sigma = _mad_sigma(e / np.sqrt(1.0 - _place_leverage(u, p.place, g, w)))
        z = e / (CAUCHY_C * sigma)
        w = 1.0 / (1.0 + z**2)  # Cauchy weights
    x, a, d = unpack(theta)
    e, _ = ranges_residual(theta)
    j = jac_of(theta, np.sqrt(w) / sigma)
    cov_c = _marginal_covariance(j, g)
    cov_anchor = np.zeros((m, 3, 3))
    for i in range(m):
        idx = a_index[i]
        ok = idx >= 0
        sub = np.zeros((3, 3))
        sub[np.ix_(ok, ok)] = cov_c[np.ix_(idx[ok] - 3 * g, idx[ok] - 3 * g)]
        cov_anchor[i] = sub
    d_sig = np.zeros(len(free_delay))
    d_sig[free_delay] = np.sqrt(np.diag(cov_c)[n_a:])
    inl = np.abs(e) < 3.0 * sigma
    rms = float(np.sqrt(np.mean(e[inl] ** 2))) if inl.any() else float("nan")
    cov_d = cov_c[n_a:, n_a:]
    return _Solution(x, cov_c[:n_a, :n_a], a, d, cov_anchor, d_sig, sigma, rms, cov_d, np.sqrt(w) / sigma)


def _profile_sigma(
    sol: _Solution,
    p: _Problem,
    ad: IntArray,
    td: IntArray,
    free_delay: BoolArray,
    u: FloatArray,
    delay_sigma: float,
    limit: float,
) -> float:
    """The sigma of a level of delays that its profile, not its linearisation, gives (m).

    The level is l = u . d over the free delays (u (F,)), with linearised sigma s = sqrt(u C u). It is moved
    by +-D (the delays along u, the least prior cost for that move) and every place is refitted alone to its
    ranges at the final weights (:func:`_refit_places`); the cost rises by c(D), and a quadratic profile
    through that rise has sigma D / sqrt(c(D)). The distances: D = PROFILE_Z s (is the linearisation right
    where it claims the 95 % interval ends?), and PROFILE_STEPS steps out to PROFILE_Z ``limit`` (does the
    profile rule out, at 95 %, every level as far as a determined one's interval could reach? A wrong local
    optimum looks quadratic close by, and the profile between it and the truth can rise before it falls).
    Returns the largest of the sigmas (never below s): a level whose profile is flat or falls somewhere
    gets a large one. Keeping the anchors and the rest of the delays where they are makes
    each rise an upper bound of the profile's: a small one is a flat profile for certain.

    It is flat where the places' free directions absorb the level, which the linearisation cannot see:
    ranges to anchors in one plane from tags in that plane grow with a tag's height h as
    sqrt(rho² + h²) = rho + h² / (2 rho), to second order, so a smaller level is paid for by heights off the
    plane (one-sided: h² >= 0) at no cost, while at h = 0 the Jacobian says the level is determined.
    """
    places, anchors, d, sw = sol.places, sol.anchors, sol.delays, sol.weights
    s = float(np.sqrt(max(float(u @ sol.delay_cov @ u), 0.0)))
    if s == 0.0:
        return 0.0
    # The normal of the anchors' best-fit plane: the direction a place's height trades against the level.
    centre = anchors.mean(axis=0)
    normal = np.linalg.svd(anchors - centre)[2][-1]
    d_free = d[free_delay]
    count = np.maximum(np.bincount(p.place, minlength=p.n_places), 1)

    def rise(shift_free: FloatArray) -> float:
        dd = d.copy()
        dd[free_delay] = d_free + shift_free
        r_corr = p.r - dd[ad] - dd[td]
        starts = [places]
        # A start at the height that explains the level's change for places near the anchors' plane:
        # ranges longer by delta need h'² = h² + 2 rho delta + delta² (rho: the place's mean range).
        delta = -np.bincount(p.place, dd[ad] + dd[td] - d[ad] - d[td], p.n_places) / count
        h = (places - centre) @ normal
        rho = np.bincount(p.place, r_corr, p.n_places) / count
        h_new = np.sqrt(np.clip(h**2 + 2.0 * rho * delta + delta**2, 0.0, None)) * np.where(h < 0, -1.0, 1.0)
        starts.append(places + (h_new - h)[:, None] * normal)
        data = _refit_places(starts, anchors, p, r_corr, sw)
        prior = float(np.sum((dd[free_delay] / delay_sigma) ** 2))
        return data + prior

    c0 = rise(np.zeros(len(d_free)))
    out = s
    far = PROFILE_Z * max(limit, s)
    for dist in (PROFILE_Z * s, *(far * np.arange(1, PROFILE_STEPS + 1) / PROFILE_STEPS)):
        for side in (-1.0, 1.0):
            c = rise(side * dist * u / float(u @ u)) - c0
            out = max(out, dist / np.sqrt(max(c, 1e-12)))
    log.debug("level profile: linearised sigma %.4f m, profile sigma %.4f m", s, out)
    return float(out)


def _refit_places(
    starts: list[FloatArray], anchors: FloatArray, p: _Problem, r_corr: FloatArray, sw: FloatArray
) -> float:
    """Weighted cost sum (sw (r - |x_g - a_m|))² of the ranges r_corr (R,) (the delays taken off) when each
    place is refitted alone from each of the starts (G, 3), the best start per place: Levenberg-Marquardt,
    batched over the places (each a 3 x 3 system)."""
    g = p.n_places
    w2 = sw**2

    def place_cost(x: FloatArray) -> FloatArray:
        e = r_corr - np.linalg.norm(x[p.place] - anchors[p.anchor], axis=1)
        return np.asarray(np.bincount(p.place, w2 * e**2, g), dtype=np.float64)

    best = np.full(g, np.inf)
    for x0 in starts:
        x = x0.copy()
        c = place_cost(x)
        lam = np.full(g, 1e-3)
        for _it in range(PLACE_ITERATIONS):
            diff = x[p.place] - anchors[p.anchor]
            dist = np.maximum(np.linalg.norm(diff, axis=1), 1e-9)
            un = diff / dist[:, None]
            e = r_corr - dist
            hess = np.zeros((g, 3, 3))
            grad = np.zeros((g, 3))
            for i in range(3):
                grad[:, i] = np.bincount(p.place, w2 * e * un[:, i], g)
                for j in range(i, 3):
                    hess[:, i, j] = hess[:, j, i] = np.bincount(p.place, w2 * un[:, i] * un[:, j], g)
            # Marquardt's damping: lambda times the diagonal (and a floor for a direction no range sees).
            damp = lam[:, None, None] * (np.diagonal(hess, axis1=1, axis2=2)[:, :, None] + 1e-9) * np.eye(3)
            step = np.linalg.solve(hess + damp, grad[:, :, None])[:, :, 0]
            trial = x + step
            c_new = place_cost(trial)
            better = c_new < c
            x[better] = trial[better]
            c = np.where(better, c_new, c)
            lam = np.where(better, lam / 3.0, lam * 10.0)
        best = np.minimum(best, c)
    return float(best.sum())


def _shape_sigma(cov: FloatArray, anchors: FloatArray, free: BoolArray) -> FloatArray:
    """Posterior sigma of the free anchor coordinates once the rigid motions of the whole scene are
    projected out: the survey's prior alone fixes the frame (a rigid motion changes no range), so the data
    are judged on the shape they determine. ``cov`` (F, F) over the F free coordinates, in their order."""
    c = anchors - anchors.mean(axis=0)
    gens = []
    for axis in np.eye(3):
        gens.append(np.broadcast_to(axis, anchors.shape))  # translations
        gens.append(np.cross(axis, c))  # small rotations about the centroid
    g = np.stack([v[free] for v in gens], axis=1)  # (F, 6)
    proj = np.eye(len(g)) - g @ np.linalg.pinv(g)
    shape = proj @ cov @ proj.T
    return np.asarray(np.sqrt(np.clip(np.diag(shape), 0.0, None)), dtype=np.float64)


def _place_leverage(u: FloatArray, place: IntArray, n_places: int, w: FloatArray) -> FloatArray:
    """Leverage of each range on its place's fix, ``h_i = w_i u_i^T (sum_place w u u^T)^+ u_i`` (u the unit
    vector from the anchor, w the range's weight), below 1.

    A place fitted to n ranges leaves its residuals a share (n - 3) / n of the noise's variance
    (E[e_i²] = sigma² (1 - h_i)), so the residuals of a flight with few ranges per place read the noise
    small: half of it with 4 ranges per place. Dividing each residual by sqrt(1 - h_i) (studentising it)
    takes that out. The anchors' corrections and the delays are shared by every range, so their share of
    a range's leverage (their number over the ranges') is left out. A place its ranges do not fix in some
    direction (a tag in its anchors' plane) gets no leverage along it (the pseudo-inverse)."""
    info = np.zeros((n_places, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            info[:, i, j] = info[:, j, i] = np.bincount(
                place, weights=w * u[:, i] * u[:, j], minlength=n_places
            )
    inv = np.linalg.pinv(info, rcond=1e-10, hermitian=True)
    h = w * np.einsum("ni,nij,nj->n", u, inv[place], u)
    return np.asarray(np.clip(h, 0.0, 1.0 - 1e-3), dtype=np.float64)


def _mad_sigma(e: FloatArray) -> float:
    """Robust noise scale of residuals (1.4826 x MAD), at least a millimetre."""
    if len(e) == 0:
        return DEFAULT_SIGMA_M
    return max(1.4826 * float(np.median(np.abs(e - np.median(e)))), 1e-3)


def _marginal_covariance(j: sp.csr_matrix, g: int) -> FloatArray:
    """Covariance of the non-place parameters: inverse of the Schur complement of the (block-diagonal
    3 x 3) place block in J^T J."""
    h = (j.T @ j).tocsr()
    n = h.shape[0]
    blocks = np.zeros((g, 3, 3))
    hp = h[: 3 * g, : 3 * g].tocoo()
    same = (hp.row // 3) == (hp.col // 3)
    blocks[hp.row[same] // 3, hp.row[same] % 3, hp.col[same] % 3] = hp.data[same]
    inv = np.linalg.inv(blocks + 1e-12 * np.eye(3))
    hpc = h[: 3 * g, 3 * g :].toarray().reshape(g, 3, n - 3 * g)
    hcc = h[3 * g :, 3 * g :].toarray()
    # S = H_cc - H_cp H_pp^-1 H_pc, summed place by place.
    s = hcc - np.einsum("gia,gij,gjb->ab", hpc, inv, hpc)
    return np.asarray(np.linalg.inv(s), dtype=np.float64)
