"""Honest quality figures: the range noise scale from the data, and the bias a fit cannot see.

What makes the covariance an estimator reports too small on real ranges, and what is done about it:

1. **The noise scale.** The solvers and trackers weigh ranges by a standard deviation sigma; 0.1 m is a
   prior (:data:`uwbswarm.estimate.DEFAULT_SIGMA_M`), not a property of the radios at hand. When the user
   gives no ``--sigma``, :func:`noise_scale` measures it from the first pass's range residuals (measured range
   minus the distance from the estimate that used it to the anchor: :func:`range_residuals`), robustly: per
   link the median is taken out (a link's steady offset is a bias, item 2) and the scale is the root mean
   square of what is left within four robust deviations, pooled over links
   (:func:`uwbswarm.estimate.noise_scale`). Residuals of a fit are smaller than the errors it fits, by the
   share of redundant ranges: a per-fix solve of n ranges for p unknowns leaves ``(n - p) / n`` of the
   variance, so the residual scale is divided by the square root of that. The residuals are always those
   of per-fix solves (made first when a tracker is asked for): a track's own residuals mix the ranges'
   noise with the misfit of its motion model, and a flexible trajectory absorbs an unknown share of
   either. The pipeline then runs the estimator asked for with that sigma, so every weight, gate,
   consistency test (status INCONSISTENT) and covariance uses it.
2. **Range biases.** A steady error on a link (antenna delay, body-to-antenna offset: +0.2 to +0.6 m on
   several real data sets) moves every fix the same way, so averaging over time or over redundant ranges
   does not shrink it, and with four anchors the fit absorbs it into the position. Its effect on a
   least-squares position is ``dx = (H^T H)^-1 H^T db`` (H: unit vectors from the anchors), so biases of a
   stated prior covariance add ``G Cov(b) G^T`` to the covariance of every estimate (:func:`with_bias_floor`):
   large along the directions the geometry observes weakly, such as z over coplanar anchors, and along
   the direction a bias common to a tag's links moves it. The priors are :data:`BIAS_SIGMA_M` per link and
   :data:`COMMON_BIAS_SIGMA_M` per tag (``--bias-sigma LINK[,COMMON]``; 0 after a calibration).

3. **The bend of weak directions.** Along a direction the anchors observe weakly, the places that fit the
   ranges as well lie on a curve: a circle about nearly collinear anchors, a sphere about a small cluster.
   A covariance is an ellipse; :func:`with_valley_bend` adds the second-order moment of that bend along the
   weakest direction, and calls an estimate ILL_CONDITIONED when its 95 % region spans more than
   :data:`~uwbswarm.estimate.MAX_VALLEY_ARC_RAD` of the curve (no ellipse describes it then).

4. **Mirrors of nearly coplanar anchors.** Floor anchors a few centimetres apart in height are not
   coplanar to any solver, yet the ranges of a tag and of its mirror below them differ by less than their
   noise. :func:`with_near_mirror` applies the side prior to such estimates (the stated ``side``, or above
   a nearly horizontal plane) or flags them AMBIGUOUS (:func:`uwbswarm.solvers.mirror.near_mirror`).

5. **The bias common to a tag's links.** Where the anchors separate it from the position, each tag's (and
   channel's) steady bias is estimated from the per-fix residuals (:func:`common_biases`, with the model
   of :mod:`uwbswarm.ranging.common_bias`) and taken off its ranges before the estimator runs; its own
   deviation then replaces :data:`COMMON_BIAS_SIGMA_M` in the bias floor. Elsewhere the prior stands: its
   mean :data:`~uwbswarm.estimate.COMMON_BIAS_MEAN_M` (uncalibrated radios read long), less what the
   ranges say against it (:func:`~uwbswarm.ranging.common_bias.kept_prior`), is taken off, and its
   deviation is in the bias floor.

Coverage, the share of estimates whose true error lies inside their reported 95 % region, is printed by
``uwbswarm evaluate`` and by ``benchmarks/bench_async.py``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray, IntArray
from uwbswarm.estimate import (
    BIAS_SIGMA_M,
    CHI2_95,
    COMMON_BIAS_MEAN_M,
    COMMON_BIAS_SIGMA_M,
    MAX_VALLEY_ARC_RAD,
    MIN_SIGMA_M,
    Estimates,
    Status,
    bias_covariance,
    noise_scale,
    seen_unknowns,
    valley_bend,
)
from uwbswarm.pipeline.inputs import RangeGroup
from uwbswarm.ranging.common_bias import DATA_SHARE_MIN, kept_prior

if TYPE_CHECKING:
    from uwbswarm.io.biases import RangeBiases
    from uwbswarm.pipeline.options import SolveOptions
    from uwbswarm.ranging.common_bias import CommonBiases

#: A tag's estimated common bias beyond which it is taken off its ranges, m (a tenth of the default range
#: sigma: below that no estimate would move by a noticeable share of its own deviation).
BIAS_RESOLVE_M = 0.01
#: Tags listed by name in a note.
MAX_TAGS_SAID = 8

__all__ = [
    "BIAS_SIGMA_M",
    "COMMON_BIAS_SIGMA_M",
    "DATA_SHARE_MIN",
    "MIN_SIGMA_M",
    "BiasUnit",
    "bias_note",
    "bias_priors",
    "bias_units",
    "common_bias_prior",
    "common_biases",
    "finish_quality",
    "fit_redundancy",
    "noise_scale",
    "range_fits",
    "range_residuals",
    "tag_biases",
    "with_bias_floor",
    "with_near_mirror",
    "with_valley_bend",
]


def range_fits(
    g: RangeGroup, estimates: list[Estimates], tags: IntArray, *, used: bool = False
) -> tuple[FloatArray, npt.NDArray[np.int64]]:
    """The estimate each range is compared with: its position (R, 3) m (NaN: none), and which estimate it
    is (R,) (the nearest one in time, as an id unique over ``estimates``; -1: none).

    The estimate of a range is its tag's at the range's epoch, or interpolated linearly in time between
    the tag's estimates around it (asynchronous ranges); channel estimates take their channel's ranges.
    With ``used``, an asynchronous range of a time-keyed table is compared with the estimate that used it
    instead (:func:`range_residuals`).
    """
    pos_out = np.full((len(g.r), 3), np.nan)
    fix_out = np.full(len(g.r), -1, np.int64)
    base = 0
    for est in estimates:
        if est.positions.ndim != 3 or est.positions.shape[-1] != 3:
            continue
        n_t, n_k = est.positions.shape[:2]
        first, base = base, base + n_t * n_k  # the ids of this estimate's fixes, whatever is skipped
        rows = np.ones(len(g.r), dtype=bool)
        if est.channel is not None and g.channel is not None:
            rows &= g.channel == est.channel
        key = g.key_values if est.key == g.key else g.t
        if key is None:
            continue
        by_use = used and est.key == g.key == "t"
        link = (
            g.anchor if not by_use or g.channel is None else g.anchor * (int(g.channel.max()) + 1) + g.channel
        )
        for j, tag in enumerate(est.tag_ids):
            k = int(np.searchsorted(tags, tag))
            if k >= len(tags) or tags[k] != tag:
                continue
            sel = rows & (g.tag == k)
            if not sel.any():
                continue
            p = est.positions[:, j]
            ok = np.isfinite(p).all(axis=1)
            if ok.sum() < 1:
                continue
            times = est.times[ok]
            at = key[sel]
            idx = np.clip(np.searchsorted(times, at), 0, len(times) - 1)
            if est.key == "epoch":
                hit = times[idx] == at
                pos = np.where(hit[:, None], p[ok][idx], np.nan)
            elif by_use:
                idx, hit = _used_index(times, at, link[sel])
                pos = np.where(hit[:, None], p[ok][idx], np.nan)
            else:
                hit = (at >= times[0]) & (at <= times[-1])
                pos = np.stack([np.interp(at, times, p[ok][:, i]) for i in range(3)], axis=1)
                pos[~hit] = np.nan
                before = np.clip(idx - 1, 0, len(times) - 1)
                idx = np.where(np.abs(times[before] - at) < np.abs(times[idx] - at), before, idx)
            where = np.flatnonzero(sel)
            pos_out[where] = pos
            fix_out[where] = np.where(hit, first + np.flatnonzero(ok)[idx] * n_k + j, -1)
    return pos_out, fix_out


def range_residuals(
    g: RangeGroup,
    estimates: list[Estimates],
    tags: IntArray,
    anchors: FloatArray,
    fits: tuple[FloatArray, npt.NDArray[np.int64]] | None = None,
) -> FloatArray:
    """Measured range minus the distance from the estimate that used it to its anchor, (R,) m (NaN: none).

    The estimate of an epoch's range is its tag's at that epoch (:func:`range_fits`). That of an asynchronous
    range is its tag's first estimate at or after it, if the range is still its link's latest then (a
    windowed fix takes each link's latest range): the fit's own residual, which the noise scale's
    redundancy correction assumes. Interpolated between the fixes around it, as :func:`range_fits` compares
    it for the bias, a range meets fixes that did not use it, and the correction inflated its whole error by
    ``sqrt(n / (n - 3))``: the scale read 1.25x the truth with 8 anchors and 1.6-1.9x with 4
    (``benchmarks/bench_honesty.py`` flights, noise 0.1-0.15 m); now 0.98-1.01x, and 0.95-1.0x over a ground
    robot's coplanar responders (``benchmarks/bench_platform.py`` scenes, with :func:`fit_redundancy`).
    ``fits``: :func:`range_fits` with ``used=True`` of these estimates, where the caller has them."""
    pos, _ = range_fits(g, estimates, tags, used=True) if fits is None else fits
    out: FloatArray = g.r - np.linalg.norm(pos - anchors[g.anchor], axis=1)
    return out


def with_inter_residuals(
    g: RangeGroup, estimates: list[Estimates], tags: IntArray, resid: FloatArray, dims: int
) -> tuple[FloatArray, IntArray, float]:
    """For a joint (cluster) solve of snapshots: the anchor ranges' residuals ``resid`` and the inter-tag
    ranges' (each measured minus the distance between its two tags' estimates at its epoch), their links
    (the inter-tag ones numbered after the anchor links) and their redundancy. (Windowed fixes of
    asynchronous ranges reuse a link's latest range in several windows, so ranges and fixes do not pair
    off: there the anchor residuals alone are kept, which read 1.04x the noise on
    ``tests/pipeline/test_solve_ranges.py``'s inter-node scene, against 1.14x pooled.)

    A joint solve spends its unknowns on both kinds of range: with three anchors per tag, the anchor ranges
    fix each tag almost exactly and the inter-tag ranges hold the redundancy, so the anchor residuals
    alone read the noise half its size (``tests/pipeline/test_coop_noise.py``: 0.026 m for 0.05). Pooled,
    their mean square is the noise's times ``(L - p N) / L`` for L ranges and N placed
    tag fixes of p unknowns each."""
    k, m = len(tags), int(g.anchor.max(initial=0)) + 1
    _, fix = range_fits(g, estimates, tags, used=True)
    out = np.full(len(g.inter_r), np.nan)
    ends: list[IntArray] = [fix[np.isfinite(resid)]]
    base = 0
    for est in estimates:
        n_t, n_k = est.positions.shape[:2]
        first, base = base, base + n_t * n_k
        key = g.inter_key
        if est.key != "epoch" or not len(key) or n_t == 0:
            continue
        col = np.full(k, -1)
        col[np.searchsorted(tags, est.tag_ids)] = np.arange(n_k)
        ja, jb = col[g.inter_a], col[g.inter_b]
        idx = np.clip(np.searchsorted(est.times, key), 0, n_t - 1)
        hit = (est.times[idx] == key) & (ja >= 0) & (jb >= 0)
        pa = est.positions[idx, np.maximum(ja, 0)]
        pb = est.positions[idx, np.maximum(jb, 0)]
        r = g.inter_r - np.linalg.norm(pa - pb, axis=1)
        good = hit & np.isfinite(r)
        out[good] = r[good]
        ends += [(first + idx * n_k + ja)[good], (first + idx * n_k + jb)[good]]
    links = np.concatenate([g.tag * m + g.anchor, k * m + g.inter_a * k + g.inter_b])
    both = np.concatenate([resid, out])
    ranges = int(np.isfinite(both).sum())
    placed = len(np.unique(np.concatenate(ends))) if ranges else 0
    redundancy = (ranges - dims * placed) / ranges if ranges > dims * placed else 1.0
    return both, links.astype(np.int64), redundancy


def fit_redundancy(estimates: list[Estimates], dims: int) -> float:
    """The mean share of a fix's range variance its residuals keep, ``(n - p) / n`` over the fixes of
    ``estimates`` with more ranges than unknowns (1 without any): n ranges, p the unknowns its ranges see,
    ``dims`` less one where its covariance is not finite (:func:`uwbswarm.estimate.seen_unknowns`). A fix
    in the plane of anchors all at one height sees no height, spends none of its ranges on it, and keeps
    (n - 2) / n: counted as n - 3, a tag in a ground robot's plane read the noise 1.2x."""
    parts = []
    for est in estimates:
        n = est.n_ranges.reshape(-1).astype(np.float64)
        if est.covariance.ndim == 4 and est.covariance.shape[:2] == est.positions.shape[:2]:
            p = seen_unknowns(est.positions, est.covariance, dims).reshape(-1)
        else:
            p = np.full(n.shape, float(dims))
        keep = n > p
        parts.append((n[keep] - p[keep]) / n[keep])
    share = np.concatenate(parts) if parts else np.zeros(0)
    return float(np.mean(share)) if len(share) else 1.0


def _used_index(
    times: FloatArray, at: FloatArray, link: IntArray
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.bool_]]:
    """For ranges at times ``at`` on links ``link``: the index into the estimates' ``times`` of the first
    estimate at or after each, and whether it used it (the range is still its link's latest then)."""
    order = np.lexsort((at, link))  # by link, then time: each range's next on its link
    following = np.full(len(at), np.inf)
    same = link[order][1:] == link[order][:-1]
    following[order[:-1][same]] = at[order][1:][same]
    idx = np.searchsorted(times, at, side="left")
    inside = idx < len(times)
    idx = np.minimum(idx, len(times) - 1)
    return idx, inside & (times[idx] < following)


def common_bias_prior(opts: SolveOptions, anchor_ids: IntArray | None = None) -> tuple[float, float]:
    """The prior (mean, standard deviation) of the bias common to each tag's links, m, that
    :func:`common_biases` estimates: the common deviation of :func:`bias_priors`, about
    :data:`~uwbswarm.estimate.COMMON_BIAS_MEAN_M` (uncalibrated radios read long), or about what a bias
    table leaves of it (:meth:`~uwbswarm.io.biases.RangeBiases.tag_delay_left`: 0 once it calibrated the
    tags), or 0 with no deviation; ``--bias-mean`` states another mean. A stated
    ``--tag-bias`` is not a prior: it is taken off and nothing is estimated."""
    common = bias_priors(opts)[1]
    if common <= 0:
        return 0.0, common
    if opts.bias_mean is not None:
        return opts.bias_mean, common
    left = None if opts.biases is None else opts.biases.tag_delay_left(anchor_ids)
    return (COMMON_BIAS_MEAN_M if left is None else left), common


#: A unit of the common bias: a tag id, and the channel its ranges came on (None without channels).
BiasUnit = tuple[int, int | None]


def bias_units(g: RangeGroup, tags: IntArray) -> tuple[IntArray, list[BiasUnit]]:
    """Which common bias each range carries: one per tag, or per tag and channel when the ranges have
    channels (a radio's delay differs by channel: 0.3 m on the Zhang static tests), but one per tag with
    tag-tag ranges (which carry no channel's). The unit index of each range (R,) and the units."""
    if g.channel is None or len(g.inter_r):
        return g.tag, [(int(t), None) for t in tags]
    channels = np.unique(g.channel)
    unit = g.tag * len(channels) + np.searchsorted(channels, g.channel)
    return unit, [(int(t), int(c)) for t in tags for c in channels]


def tag_biases(
    g: RangeGroup,
    probe: list[Estimates],
    tags: IntArray,
    anchors: FloatArray,
    sigma: float,
    prior_sigma: float,
    link_sigma: float,
    *,
    prior_mean: float | FloatArray = 0.0,
    dims: int = 3,
) -> CommonBiases:
    """The bias common to each unit's links (:func:`bias_units`) that is left in ``g``, from the residuals of
    per-fix estimates ``probe`` (:func:`uwbswarm.ranging.common_bias.fit_common_biases`), with the prior
    ``prior_mean`` (what is left of the prior's mean once ``g`` holds ranges with some of it removed; per
    unit) and ``prior_sigma``, and each link's own part spread by ``link_sigma``. Asynchronous ranges are
    credited to the fix nearest them in time."""
    from uwbswarm.ranging.common_bias import fit_common_biases

    pos, fix = range_fits(g, probe, tags)
    diff = pos - anchors[g.anchor]
    dist = np.linalg.norm(diff, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = diff / dist[:, None]
    # Only fixes the geometry determines speak: one in the valley of a weak direction (a tag slid into
    # the plane of nearly coplanar anchors) would read the bias as separable from its move, as the
    # linearisation there has lost the direction that confounds them. So would one in that plane, which
    # no range sees the height of (its covariance is not finite): there the height trades with the bias at
    # second order (h² / 2 rho), and such fixes had a tag in a ground robot's plane read its +0.09 m as
    # -0.05 m with 94 % "from the ranges" (benchmarks/bench_platform.py).
    bent = [_unobserved(with_valley_bend(e, anchors, dims=dims)[0])[0] for e in probe if _fits_of(e)]
    status = np.concatenate([e.status.reshape(-1) for e in bent]) if bent else np.zeros(0, np.int64)
    sound = (fix >= 0) & (status[np.maximum(fix, 0)] == Status.OK) if len(status) else fix >= 0
    resid = np.where(sound, g.r - dist, np.nan)
    unit, units = bias_units(g, tags)
    return fit_common_biases(
        u[:, :dims],
        resid,
        fix,
        unit,
        unit * len(anchors) + g.anchor,
        len(units),
        sigma=sigma,
        prior_mean=prior_mean,
        prior_sigma=prior_sigma,
        link_sigma=link_sigma,
    )


def _fits_of(est: Estimates) -> bool:
    """Whether :func:`range_fits` compares ranges with ``est`` (positions per time and tag)."""
    return est.positions.ndim == 3 and est.positions.shape[-1] == 3


def common_biases(
    g: RangeGroup,
    probe: list[Estimates],
    per_fix: Callable[[RangeGroup, float], list[Estimates]],
    tags: IntArray,
    anchors: FloatArray,
    sigma: float,
    opts: SolveOptions,
    *,
    prior_mean: float = 0.0,
) -> tuple[RangeGroup, dict[BiasUnit, float] | None, str, bool]:
    """Each tag's (and channel's) common range bias from the residuals of per-fix estimates ``probe``
    (:func:`tag_biases`; ``per_fix`` solves them again for the second round), with the prior deviation
    of :func:`common_bias_prior`. A unit whose ranges give at least :data:`DATA_SHARE_MIN` of the
    information has its estimate about 0 taken off: the mean ``prior_mean`` is the population's, not the
    radio's, and does not pull an estimate the ranges make. Any other unit keeps the prior, about its mean:
    what is taken off is the posterior mean under N(prior_mean, deviation²), ``share * data + (1 - share) *
    prior_mean`` (the prior's mean alone over coplanar anchors, whose ranges say nothing of it; less where
    they say something, as links that disagree leave the Zhang flights' tags), and its deviation stays the
    prior's. Returns the ranges without the biases, the deviation of each unit's (None when every unit kept
    the prior), the note, and whether the ranges changed."""
    dims = 2 if opts.two_d else 3
    prior_sigma = common_bias_prior(opts)[1]
    link = bias_priors(opts)[0]
    unit, units = bias_units(g, tags)
    # A second round, linearised about the fixes of the corrected ranges, only where the first one already
    # stands: over coplanar anchors a second round about fixes of ranges made shorter ran away (a tag pulled
    # toward their plane reads its curvature as more bias: +0.14 then +0.11 m on unbiased ranges).
    removed = np.zeros(len(units))
    shifted = g
    for round_ in range(2):
        if round_:
            probe = per_fix(shifted, sigma)
        fit = tag_biases(
            shifted, probe, tags, anchors, sigma, prior_sigma, link, prior_mean=-removed, dims=dims
        )
        removed = removed + np.where(fit.data_share >= DATA_SHARE_MIN, fit.bias, 0.0)
        shifted = _without_biases(g, removed, unit)
        if not (np.abs(fit.bias) > BIAS_RESOLVE_M).any() or (fit.data_share < DATA_SHARE_MIN).all():
            break
    trusted = fit.data_share >= DATA_SHARE_MIN
    # A unit trusted in the first round but not the second keeps what the first took off: the second's fit
    # is about it (its prior mean was -removed).
    removed = np.where(trusted, removed, removed + kept_prior(fit.bias, fit.data_share, prior_mean))
    changed = bool((np.abs(removed) > BIAS_RESOLVE_M).any())
    shifted = _without_biases(g, removed, unit) if changed else g
    if not trusted.any():
        return shifted, None, bias_note(units, None, None, None, (prior_mean, prior_sigma)), changed
    sd = np.where(trusted, fit.sigma, prior_sigma)
    share = np.where(trusted, fit.data_share, 0.0)
    note = bias_note(units, removed, sd, share, (prior_mean, prior_sigma))
    return shifted, dict(zip(units, sd.tolist(), strict=True)), note, changed


def _without_biases(g: RangeGroup, removed: FloatArray, unit: IntArray) -> RangeGroup:
    """``g`` less each unit's bias ``removed``: from its anchor ranges, and from each tag-tag range the mean
    of its two tags' (units are tags then, :func:`bias_units`).

    A tag's common bias ``c_k = d_k + mean_m d_m`` holds its own delay and the anchors' mean (range units),
    a tag-tag range ``d_i + d_j``: with radios alike (one make and model, as in a cluster) that is
    ``(c_i + c_j) / 2``. TIERS case 4 against its mocap: tag-anchor links read +0.38 m long on average,
    tag-tag links +0.38 m, anchor-anchor links +0.40 m."""
    if not len(g.inter_r):
        return dataclasses.replace(g, r=g.r - removed[unit])
    both = 0.5 * (removed[g.inter_a] + removed[g.inter_b])
    return dataclasses.replace(g, r=g.r - removed[unit], inter_r=g.inter_r - both)


def bias_note(
    units: list[BiasUnit],
    bias: FloatArray | None,
    sd: FloatArray | None,
    share: FloatArray | None,
    prior: tuple[float, float],
) -> str:
    """What :func:`common_biases` says: each unit's bias, deviation and share from the ranges (None: no
    unit's estimate stands), and the prior (mean, deviation) the others keep."""
    mean, dev = prior
    kept = (
        f"the prior {mean:+.3g} +- {dev:.3g} m taken off their ranges, less what they say against it"
        if mean
        else f"the prior 0 +- {dev:.3g} m stands"
    )
    hint = "--tag-bias M states it, --bias-sigma LINK,0 for calibrated radios"
    if bias is None or sd is None or share is None:
        return f"range bias common to each tag's links: the ranges do not determine it, so {kept} ({hint})"
    shown = [
        f"{t}{'' if c is None else f' ch{c}'} {b:+.2f} +- {s:.2f} m ({f:.0%} from the ranges)"
        for (t, c), b, s, f in zip(units, bias, sd, share, strict=True)
        if f > 0
    ]
    more = f" and {len(shown) - MAX_TAGS_SAID} more" if len(shown) > MAX_TAGS_SAID else ""
    rest = int(np.sum(share == 0))
    kind = "tags" if units[0][1] is None else "tag-channels"
    left = f"; {rest} {kind} not determined: {kept}" if rest else ""
    return (
        f"range bias common to each tag's links, estimated from the per-fix residuals (prior deviation "
        f"{dev:g} m) and taken off its ranges: tag {', '.join(shown[:MAX_TAGS_SAID])}{more}{left} ({hint})"
    )


def with_bias_floor(
    est: Estimates,
    anchors: FloatArray,
    sigma_link: float,
    sigma_common: float | FloatArray,
    *,
    dims: int = 3,
    anchor_covariance: FloatArray | None = None,
) -> Estimates:
    """``est`` with the covariance of range biases added to each position covariance (module notes), and
    that of the anchors' positions where they come with one (a calibration's sigma columns).

    The biases are ``b = b_common + b_link`` per range: one part common to a tag's links (its own antenna
    delay), standard deviation ``sigma_common``, and one per link, ``sigma_link``. Through the least-squares
    sensitivity ``G = (H^T H)^-1 H^T`` they add ``sigma_link^2 (H^T H)^-1 + sigma_common^2 (G 1)(G 1)^T``.
    H holds the unit vectors from every anchor to the estimate (with ``dims = 2`` their horizontal parts,
    height known); a direction H does not observe at all gets nothing added. ``sigma_common`` may hold one
    value per tag of ``est`` (K,).
    """
    quiet = sigma_link <= 0 and bool(np.all(np.asarray(sigma_common) <= 0)) and anchor_covariance is None
    if quiet or est.covariance.ndim != 4 or est.covariance.shape[-1] != 3:
        return est
    cov = est.covariance + bias_covariance(
        est.positions, anchors, sigma_link, sigma_common, dims=dims, anchor_covariance=anchor_covariance
    )
    cov[~np.isfinite(est.positions).all(axis=-1)] = np.nan
    return dataclasses.replace(est, covariance=cov)


def _joint(est: Estimates) -> bool:
    """Whether ``est`` are joint (cluster) fixes."""
    return est.method.startswith("cooperative")


def _anchors_alone(est: Estimates) -> bool:
    """Estimates of tags whose valleys and mirrors the anchors alone shape: not cooperative ones (ranges
    between tags shape theirs) nor rigid-body poses (so do the body's tag offsets)."""
    return est.covariance.ndim == 4 and est.orientation is None and not _joint(est)


def _cluster_side(
    est: Estimates, anchors: FloatArray, sigma: float, side: str | None, bias_sigma: float
) -> tuple[Estimates, int, int, str | None]:
    """:func:`with_near_mirror` for joint (cluster) fixes: over coplanar anchors, or anchors flat for these
    radios (:func:`uwbswarm.solvers.mirror.track_mirror`), the mirror of a whole epoch's cluster across
    their plane fits its anchor ranges as well, and its tag-tag ranges exactly (a reflection keeps every
    distance). An epoch whose located tags lie on the wrong side of the prior on average has them all
    reflected (one tag alone would break its tag-tag ranges). Without a prior nothing is moved: the
    estimates' statuses stand, and their covariances hold the weak height."""
    from uwbswarm.solvers.mirror import reflect_across, track_mirror

    mirror = track_mirror(anchors, float(np.hypot(sigma, bias_sigma)), side)
    if mirror is None or mirror.side is None or est.positions.ndim != 3:
        return est, 0, 0, None
    p: FloatArray = est.positions.copy()
    cov: FloatArray = est.covariance.copy()
    located = np.asarray(np.isfinite(p).all(axis=-1), dtype=bool)
    heights: FloatArray = (np.where(located[..., None], p, 0.0) - mirror.point) @ mirror.normal
    off = np.where(located, heights, 0.0)
    count = located.sum(axis=1)
    mean = np.divide(off.sum(axis=1), count, out=np.zeros(len(count)), where=count > 0)
    wrong = (mean < 0) if str(mirror.side) == "above" else (mean > 0)
    which = wrong[:, None] & located
    reflect_across(mirror.point, mirror.normal, p, cov, which)
    moved = int(which.sum())
    out = dataclasses.replace(est, positions=p, covariance=cov) if moved else est
    return out, moved, 0, str(mirror.side)


def with_valley_bend(est: Estimates, anchors: FloatArray, *, dims: int = 3) -> tuple[Estimates, int]:
    """``est`` with the second-order bend of its weakest direction in the covariance, and OK estimates whose
    95 % region spans more than MAX_VALLEY_ARC_RAD of their valley ILL_CONDITIONED
    (:func:`uwbswarm.estimate.valley_bend`); also how many it so marked."""
    if not _anchors_alone(est):
        return est, 0
    extra, arc = valley_bend(est.positions, est.covariance, anchors, dims=dims)
    curved = (est.status == Status.OK) & (arc > MAX_VALLEY_ARC_RAD)
    out = dataclasses.replace(
        est,
        covariance=est.covariance + extra,
        status=np.where(curved, int(Status.ILL_CONDITIONED), est.status),
    )
    return out, int(curved.sum())


def with_near_mirror(
    est: Estimates,
    anchors: FloatArray,
    sigma: float,
    side: str | None,
    *,
    dims: int = 3,
    bias_sigma: float = 0.0,
) -> tuple[Estimates, int, int, str | None]:
    """``est`` with the estimates whose mirror the ranges cannot tell apart moved to the side prior, or
    AMBIGUOUS without one (:func:`uwbswarm.solvers.mirror.near_mirror`; in 2-D across the anchors'
    line, fixes only, flagged only); also the counts moved and ambiguous, and the side applied.
    Estimates of tags against the anchors only (:func:`_anchors_alone`)."""
    from uwbswarm.solvers.mirror import near_mirror

    if _joint(est) and dims == 3:
        return _cluster_side(est, anchors, sigma, side, bias_sigma)
    if not _anchors_alone(est):
        return est, 0, 0, None
    if dims == 2 and est.velocities is not None:
        # A track across nearly collinear anchors keeps the side it started on, and its covariance holds
        # about one set of ranges across the line, not its history: no side prior can speak for it here.
        return est, 0, 0, None
    got = near_mirror(
        anchors, est.positions, est.covariance, sigma, side, est.velocities, dims=dims, bias_sigma=bias_sigma
    )
    status = np.where(got.ambiguous & (est.status == Status.OK), int(Status.AMBIGUOUS), est.status)
    out = dataclasses.replace(
        est, positions=got.positions, covariance=got.covariance, velocities=got.velocities, status=status
    )
    return out, int(got.moved.sum()), int(got.ambiguous.sum()), None if got.side is None else str(got.side)


def bias_priors(opts: SolveOptions) -> tuple[float, float]:
    """The standard deviations (m) of the range biases left, per link and common to a tag's links: the
    priors, or ``--bias-sigma`` (which :func:`uwbswarm.pipeline.solve_ranges` sets from a bias table with
    :func:`table_bias_priors`)."""
    if opts.bias_sigma is not None:
        return opts.bias_sigma
    return BIAS_SIGMA_M, COMMON_BIAS_SIGMA_M


def table_bias_priors(biases: RangeBiases, anchor_ids: IntArray, tag_ids: IntArray) -> tuple[float, float]:
    """What remains of the biases after a bias table, per link and common to a tag's links, m.

    Per link: the RMS over the solve's anchors of each one's own uncertainty, its rows' ``sigma_m`` (0 where
    a row states none) where the table measured it, else this pipeline's prior (an anchor the table does
    not name, or one a calibration kept at its prior, is an uncalibrated radio). Common to a tag's links:
    the same over the solve's tags, from the tags' own rows. A table of the tags' delays alone leaves every
    link at its prior (it said 0, and TIERS case 2's smoother covered 13 % of its errors instead of 100 %);
    rows of nodes the solve does not have count for nothing."""
    measured = biases.measured()
    sigma = np.where(np.isfinite(biases.sigma), biases.sigma, 0.0)

    def rms(ids: IntArray, own: npt.NDArray[np.bool_], column: FloatArray, prior: float) -> float:
        if not len(ids):
            return prior
        each = []
        for node in ids.tolist():
            rows = own & measured & (column == node)
            each.append(float(np.sqrt(np.mean(sigma[rows] ** 2))) if rows.any() else prior)
        return float(np.sqrt(np.mean(np.square(each))))

    per_anchor = np.isfinite(biases.anchor) & np.isnan(biases.tag)
    per_tag = biases.tags_own(anchor_ids)
    return (
        rms(anchor_ids, per_anchor, biases.anchor, BIAS_SIGMA_M),
        rms(tag_ids, per_tag, biases.node, COMMON_BIAS_SIGMA_M),
    )


def finish_quality(
    out: list[Estimates],
    anchors: FloatArray,
    opts: SolveOptions,
    sigma: float,
    tag_common: dict[BiasUnit, float] | None = None,
    anchor_covariance: FloatArray | None = None,
    reach: float | None = None,
) -> tuple[list[Estimates], list[str]]:
    """The pipeline's last step on every estimate, with what it says for the notes: the side prior for
    mirrors of nearly coplanar anchors (in 2-D: flags for mirrors of nearly collinear ones), the bias
    floor at the priors (or what a calibration left of them), the valley bend, and UNOBSERVABLE for an OK
    position without a finite covariance. ``sigma`` is the range noise scale the estimates were solved
    with; ``tag_common`` the deviation of each tag's (and channel's) common bias where it was estimated
    (m; the prior for the others); ``anchor_covariance`` (M, 3, 3) how well the anchors are known, where
    their table says it; ``reach`` how far the run's ranges reach (m), beyond which no OK estimate's 95 %
    region may (:func:`_beyond_reach`)."""
    said: list[str] = []
    dims = 2 if opts.two_d else 3
    link, common = bias_priors(opts)

    def per_tag(est: Estimates) -> float | FloatArray:
        if not tag_common:
            return common
        out = []
        for t in est.tag_ids.tolist():
            # A fused estimate of channels with biases of their own: the widest of their deviations.
            mine = [
                v
                for (u, c), v in tag_common.items()
                if u == t and (est.channel is None or c in (est.channel, None))
            ]
            out.append(max(mine, default=common))
        return np.array(out)

    # The mirror first: how many range sets an estimate holds is read from its own covariance.
    mirrored = [with_near_mirror(e, anchors, sigma, opts.side, dims=dims, bias_sigma=link) for e in out]
    out = [m[0] for m in mirrored]
    moved, ambiguous = sum(m[1] for m in mirrored), sum(m[2] for m in mirrored)
    side = next((m[3] for m in mirrored if m[3] is not None), None)
    if moved:
        said.append(
            f"{moved} estimates whose mirror across the anchors' (best-fit) plane fits the ranges as well "
            f"were moved to the side {side} it (the side prior; --side sets it)"
        )
    if ambiguous:
        from uwbswarm.geometry.anchors import near_line

        # Anchors near one line leave a circle in 3-D, not a mirror: no side resolves it (solve's note).
        if dims == 3 and near_line(anchors) is not None:
            said.append(
                f"{ambiguous} estimates have other places on the circle about the anchors' line that fit "
                "the ranges as well: AMBIGUOUS"
            )
        else:
            where = "nearly collinear line (2-D)" if dims == 2 else "nearly coplanar plane"
            said.append(
                f"{ambiguous} estimates have a mirror across the anchors' {where} that fits the ranges as "
                "well: AMBIGUOUS" + ("" if dims == 2 else " (--side above|below resolves it)")
            )
    if link > 0 or common > 0 or anchor_covariance is not None:
        # A joint (cluster) solve holds its bias floor already, through the tag-tag ranges too
        # (:func:`uwbswarm.coop.joint.bias_floor`): only the anchors' own sigmas are added to it here.
        out = [
            with_bias_floor(
                e,
                anchors,
                0.0 if _joint(e) else link,
                0.0 if _joint(e) else per_tag(e),
                dims=dims,
                anchor_covariance=anchor_covariance,
            )
            for e in out
        ]
        what = "the estimate's deviation" if tag_common else f"{common:.3g} m"
        hint = "(what the bias table leaves" if opts.biases is not None else "(--bias-sigma LINK,COMMON; 0,0"
        said.append(
            f"covariances include range-bias priors of {link:.3g} m per link and {what} per tag "
            f"{hint} once calibrated)"
            + (", and the anchors' own sigma columns" if anchor_covariance is not None else "")
        )
    bent = [with_valley_bend(e, anchors, dims=dims) for e in out]
    curved = sum(b[1] for b in bent)
    if curved:
        said.append(
            f"{curved} estimates ILL_CONDITIONED: their 95 % region spans more than "
            f"{MAX_VALLEY_ARC_RAD:g} rad of the curve of places that fit the ranges as well (clustered or "
            "nearly collinear anchors, or a tag near their plane)"
        )
    if reach is not None:
        wide = [_beyond_reach(b[0], reach, dims) for b in bent]
        count = sum(w[1] for w in wide)
        if count:
            said.append(
                f"{count} estimates ILL_CONDITIONED: their 95 % region reaches farther than the run's ranges "
                f"({reach:.3g} m with the anchors' extent): the ranges do not place them"
            )
        bent = wide
    unseen = [_unobserved(b[0]) for b in bent]
    agreed, count = with_channel_agreement([u[0] for u in unseen])
    if count:
        said.append(
            f"{count} per-channel estimates INCONSISTENT: most other channels' estimates of the same tag "
            f"and epoch lie off them beyond both regions (chi-square(3) {1 - CHANNELS_ALPHA:.1%})"
        )
        unseen = [(a, u[1]) for a, u in zip(agreed, unseen, strict=True)]
    count = sum(u[1] for u in unseen)
    if count:
        said.append(
            f"{count} estimates UNOBSERVABLE: the ranges leave a direction of the position undetermined "
            "(e.g. a tag in coplanar anchors' plane, where no range sees its height), so their covariance is "
            "not finite and their sigma columns are empty"
        )
    return [u[0] for u in unseen], said


#: False-alarm rate of :func:`with_channel_agreement`'s test of a channel against the others.
CHANNELS_ALPHA = 0.001


def with_channel_agreement(out: list[Estimates]) -> tuple[list[Estimates], int]:
    """Per-channel estimates (``--channels each``) checked against each other: an OK estimate that most of
    the other channels' OK estimates of the same tag at the same time (or epoch) lie off, beyond both
    regions, is INCONSISTENT; with the count so marked.

    The channels measure one place through their own ranges, so their errors are independent: two
    estimates (covariances P, Q) differ by d of covariance ``P + Q``, and they disagree when its Mahalanobis
    distance² exceeds chi-square(3) at :data:`CHANNELS_ALPHA`. Each disagreement counts against both; an
    estimate is marked when more of the others disagree with it than agree (so a lone pair that disagrees
    is marked whole: nothing says which is right). On simulated Zhang flights the flight smoother per
    channel had 14-26 OK rows 1-2.3 m off at sigmas of 0.1-0.4 m, where its fused estimate had none."""
    from scipy.special import chdtri

    chans = [i for i, e in enumerate(out) if e.channel is not None and e.covariance.ndim == 4]
    if len(chans) < 2:
        return out, 0
    limit = float(chdtri(3, CHANNELS_ALPHA))
    keys = np.unique(np.concatenate([out[i].times for i in chans]))
    tags = np.unique(np.concatenate([out[i].tag_ids for i in chans]))
    c, n_t, n_k = len(chans), len(keys), len(tags)
    pos = np.zeros((c, n_t, n_k, 3))
    cov = np.tile(np.eye(3), (c, n_t, n_k, 1, 1))
    ok = np.zeros((c, n_t, n_k), dtype=bool)
    where = []
    for j, i in enumerate(chans):
        e = out[i]
        ti, ki = np.searchsorted(keys, e.times), np.searchsorted(tags, e.tag_ids)
        where.append((ti, ki))
        good = (
            (e.status == Status.OK)
            & np.isfinite(e.positions).all(axis=-1)
            & np.isfinite(e.covariance).all(axis=(-1, -2))
        )
        ok[j][np.ix_(ti, ki)] = good
        pos[j][np.ix_(ti, ki)] = np.where(good[..., None], e.positions, 0.0)
        cov[j][np.ix_(ti, ki)] = np.where(good[..., None, None], e.covariance, np.eye(3))
    agree = np.zeros((c, n_t, n_k), dtype=np.int64)
    differ = np.zeros((c, n_t, n_k), dtype=np.int64)
    for j in range(c):
        for o in range(j + 1, c):
            both = ok[j] & ok[o]
            if not both.any():
                continue
            d = pos[j][both] - pos[o][both]
            joint = cov[j][both] + cov[o][both]
            off = np.zeros(both.shape, dtype=bool)
            off[both] = np.einsum("ni,nij,nj->n", d, np.linalg.pinv(joint, hermitian=True), d) > limit
            for a in (j, o):
                differ[a] += off
                agree[a] += both & ~off
    marked = 0
    result = list(out)
    for j, i in enumerate(chans):
        ti, ki = where[j]
        bad = (ok[j] & (differ[j] > agree[j]))[np.ix_(ti, ki)]
        if bad.any():
            e = out[i]
            result[i] = dataclasses.replace(e, status=np.where(bad, int(Status.INCONSISTENT), e.status))
            marked += int(bad.sum())
    return result, marked


def _beyond_reach(est: Estimates, reach: float, dims: int) -> tuple[Estimates, int]:
    """OK estimates whose 95 % region (radius ``sqrt(chi2_D(0.95) lam_max)``) reaches farther than
    ``reach``, how far the run's ranges reach (m), are ILL_CONDITIONED: the region holds places no range of
    the run came near, so the ranges did not place them (a track after a responder moved 2 m: OK at
    z = 167 m, sigma_z 133 m, covered by its sigma alone). Also how many were OK."""
    if est.covariance.ndim != 4:
        return est, 0
    cov = est.covariance[..., :dims, :dims]
    finite = np.isfinite(cov).all(axis=(-1, -2))
    big = np.zeros(finite.shape)
    if finite.any():
        big[finite] = np.linalg.eigvalsh(cov[finite])[..., -1]
    wide = finite & (est.status == Status.OK) & (np.sqrt(CHI2_95[dims] * np.maximum(big, 0.0)) > reach)
    if not wide.any():
        return est, 0
    status = np.where(wide, int(Status.ILL_CONDITIONED), est.status)
    return dataclasses.replace(est, status=status), int(wide.sum())


def _unobserved(est: Estimates) -> tuple[Estimates, int]:
    """An OK position without a finite covariance is not OK: its geometry does not determine it. Also how
    many were OK."""
    if est.covariance.ndim != 4:
        return est, 0
    pos = np.isfinite(est.positions).all(axis=-1)
    cov = np.isfinite(est.covariance).all(axis=(-1, -2))
    bad = pos & ~cov & (est.status == Status.OK)
    if not bad.any():
        return est, 0
    return dataclasses.replace(est, status=np.where(bad, int(Status.UNOBSERVABLE), est.status)), int(
        bad.sum()
    )
