"""The honest-quality wrapping of one solve: the probes that measure each tag's common range bias and the
range noise scale from per-fix residuals, the one run of the estimator asked for on what they found, and the
steps after it (:func:`uwbswarm.pipeline.quality.finish_quality`). :func:`uwbswarm.pipeline.solve_ranges`
calls :func:`solve_honestly` with its own solve of one group of ranges.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import TYPE_CHECKING

from uwbswarm.arrays import FloatArray, IntArray
from uwbswarm.errors import DatasetError
from uwbswarm.estimate import DEFAULT_SIGMA_M, MAX_SIGMA_M, Estimates
from uwbswarm.pipeline.calibrate import calibrates
from uwbswarm.pipeline.inputs import RangeGroup, is_asynchronous, keep_rows, without_inter
from uwbswarm.pipeline.options import CalibrationMode, SolveOptions, TrackMode
from uwbswarm.pipeline.quality import (
    BiasUnit,
    bias_priors,
    common_bias_prior,
    common_biases,
    finish_quality,
    fit_redundancy,
    noise_scale,
    range_fits,
    range_residuals,
    with_inter_residuals,
    with_near_mirror,
)
from uwbswarm.solvers.methods import Method

if TYPE_CHECKING:
    from uwbswarm.io.tables import Anchors

__all__ = ["SolveGroup", "drop_short", "fits_own_bias", "flight_for_smoother", "solve_honestly"]

#: The pipeline's solve of one group: (ranges, tag ids, anchors, options, notes) to (estimates per
#: channel, asynchronous, method).
SolveGroup = Callable[
    [RangeGroup, IntArray, "Anchors", SolveOptions, list[str]], tuple[list[Estimates], bool, str]
]


def solve_honestly(
    g: RangeGroup,
    tags: IntArray,
    anchors: Anchors,
    opts: SolveOptions,
    notes: list[str],
    solve_group: SolveGroup,
    source: str = "ranges",
) -> tuple[list[Estimates], bool, str, list[str]]:
    """Each tag's common range bias and the noise scale from the residuals of per-fix estimates, then the
    estimator asked for, once, on the corrected ranges at that scale, then :func:`finish_quality` (the side
    prior for mirrors of nearly coplanar anchors, the bias floor and the valley bend). Returns the
    estimates, whether the ranges are asynchronous, the method and what it says for the notes.
    ``solve_group`` is the pipeline's solve of one group with given options (``pipeline.solve``);
    ``source`` names the ranges in an error (a noise scale beyond :data:`~uwbswarm.estimate.MAX_SIGMA_M`)."""
    said: list[str] = []
    if opts.tag_bias:
        also = " and tag-tag range" if len(g.inter_r) else ""
        said.append(f"{opts.tag_bias:g} m taken off every anchor range{also} (--tag-bias)")
    dims = 2 if opts.two_d else 3
    sigma = DEFAULT_SIGMA_M if opts.sigma is None else opts.sigma
    measure_sigma = opts.sigma is None and opts.estimate_sigma
    prior_mean, prior_sigma = common_bias_prior(opts, anchors.ids)
    measure_bias = opts.tag_bias is None and prior_sigma > 0 and not fits_own_bias(g, opts)
    # The smoother's delay calibration, which measures the delays from the ranges of known geometry.
    calibrating = calibrates(opts) and bool(len(g.pair_r) or opts.x0 is not None)
    tag_common: dict[BiasUnit, float] | None = None
    per_fix_out = opts.track is TrackMode.NONE
    fixes: list[Estimates] | None = None  # per-fix estimates of ``g`` at ``sigma``, with the asked method
    probe_notes: list[str] = []  # what the latest probe of the asked method said (the output's, if it is)
    if (measure_sigma or measure_bias) and not opts.bodies:
        link = bias_priors(opts)[0]

        def solve_fixes(group: RangeGroup, scale: float, method: Method | None = None) -> list[Estimates]:
            plain = dataclasses.replace(opts, track=TrackMode.NONE, sigma=scale, method=method or opts.method)
            own: list[str] = []
            if per_fix_out and method is None:  # the latest such probe may be the output: its notes kept
                probe_notes.clear()
                own = probe_notes
            return solve_group(group, tags, anchors, plain, own)[0]

        def sided(estimates: list[Estimates], scale: float) -> list[Estimates]:
            # Both come from per-fix residuals: a track's own residuals hold its model's misfit (a UAV that
            # jumps between points), not only the ranges' noise. Fixes that flip between a nearly coplanar
            # layout's mirrors would read the flips as noise (an asynchronous range is compared with the
            # fixes around it): the side prior first.
            return [
                with_near_mirror(e, anchors.positions, scale, opts.side, dims=dims, bias_sigma=link)[0]
                for e in estimates
            ]

        if measure_bias:
            # The bias first: a common bias left in the ranges reads as noise where the geometry varies. Its
            # fixes use every range (Gauss-Newton): a fix that left some out (auto's fault exclusion, which
            # takes a large common bias for NLOS) does not fit the residuals it is compared with, and the
            # bias fit's own Huber weights answer for NLOS ranges.
            # With tag-tag ranges too, per-tag fixes of the anchor ranges alone: a cluster's tag-tag ranges
            # show its biases, so its joint fixes fail their residual tests and say nothing of them (only
            # fixes whose status is OK speak). What is found comes off the tag-tag ranges too (radios alike).
            def plain_fixes(group: RangeGroup, scale: float) -> list[Estimates]:
                return sided(solve_fixes(without_inter(group), scale, Method.GN), scale)

            if opts.method is Method.GN and not len(g.inter_r):
                fixes = solve_fixes(g, sigma)
            first = sided(fixes, sigma) if fixes is not None else plain_fixes(g, sigma)
            g2, tag_common, note, changed = common_biases(
                g, first, plain_fixes, tags, anchors.positions, sigma, opts, prior_mean=prior_mean
            )
            if calibrating and tag_common is None:
                # No tag's bias is determined: the delays measured from the ranges of known geometry, not the
                # prior, stand for it.
                changed = False
                said.append(
                    "range bias common to each tag's links: the ranges do not determine it; the smoother's "
                    "delay calibration measures the delays from the ranges of known geometry instead"
                )
            else:
                said.append(note)
                if changed and len(g.inter_r):
                    said.append(
                        "the mean of its two tags' common biases taken off each tag-tag range too "
                        "(radios alike)"
                    )
            if changed:
                g, fixes = g2, None
                said.extend(drop_short(g))
                if opts.calibrate is CalibrationMode.AUTO and calibrating:
                    # The smoother's delay calibration would take the anchors' delays off again: the common
                    # bias found holds the tag's delay and their mean.
                    opts = dataclasses.replace(opts, calibrate=CalibrationMode.NONE)
                    said.append(
                        "node delays not calibrated: the common bias taken off each tag's ranges holds them "
                        "(--tag-bias 0 calibrates them instead)"
                    )
        if measure_sigma:
            # The scale of the asked method's fixes, made again once at the scale found when that is more
            # than 10 % from the one they were made at: a fit that excludes faults at too small a scale
            # (the prior, under noisier radios) drops ranges that are merely noisy, and its residuals then
            # read the scale 5-7 % low (bench_honesty flights; a second pass reads 0.147-0.152 m for 0.15).
            scale, at = None, sigma
            resid = None
            for _ in range(2):
                if fixes is None:
                    fixes = solve_fixes(g, at)
                probe = sided(fixes, at)
                fits = range_fits(g, probe, tags, used=True)
                resid = range_residuals(g, probe, tags, anchors.positions, fits)
                pooled, links = resid, g.tag * len(anchors.ids) + g.anchor
                if len(g.inter_r) and g.key == "epoch":  # a joint solve: its inter-tag ranges hold redundancy
                    pooled, links, redundancy = with_inter_residuals(g, probe, tags, resid, dims)
                else:
                    redundancy = fit_redundancy(probe, dims)
                scale = noise_scale(pooled, links, redundancy)
                if scale is None or abs(scale / at - 1.0) <= 0.1:
                    break
                at, fixes = scale, None
            if scale is not None and scale > MAX_SIGMA_M:
                raise DatasetError(
                    f"{source}: the ranges do not fit the anchors: their noise scale, measured from the "
                    f"per-fix residuals, is {scale:.3g} m, beyond {MAX_SIGMA_M:g} m "
                    f"({MAX_SIGMA_M / DEFAULT_SIGMA_M:g} times the radios' rated accuracy); check that "
                    "tag_id and anchor_id are not swapped, that the anchors table and its ids are this "
                    "run's, and that both are in metres (--sigma states a scale)"
                )
            if resid is not None:
                said.extend(anchor_misfits(resid, g.anchor, g.tag * len(anchors.ids) + g.anchor, anchors.ids))
                if opts.bias_sigma is None or opts.bias_sigma_from_table:
                    # A table's rows leave what they measured (or, where a calibration determined nothing,
                    # the prior): the links' spread, measured after its offsets, may show more is left.
                    opts, raised = _measured_link_prior(
                        opts, resid, g, anchors.positions, redundancy, fits, dims
                    )
                    said.extend(raised)
            if at != sigma:
                fixes = None  # made at another scale than the output's
            if scale is not None and abs(scale / DEFAULT_SIGMA_M - 1.0) > 0.1:
                sigma, fixes = scale, None
                said.append(
                    f"range noise scale {scale:.3f} m, measured from the per-fix residuals (robust, per "
                    f"link; the prior was {DEFAULT_SIGMA_M} m; --sigma sets it)"
                )
    if len(g.inter_r) and tag_common:
        # The joint solve's bias floor takes each tag's common deviation where its bias was estimated.
        common = bias_priors(opts)[1]
        each = tuple(float(tag_common.get((int(t), None), common)) for t in tags)
        opts, fixes = dataclasses.replace(opts, tag_bias_sigma=each), None
    if per_fix_out and fixes is not None:
        out = fixes  # the probe is the output
        notes.extend(probe_notes)
    else:
        out = solve_group(g, tags, anchors, dataclasses.replace(opts, sigma=sigma), notes)[0]
    reach = _reach(g, anchors.positions)
    out, finished = finish_quality(
        out, anchors.positions, opts, sigma, tag_common, anchors.covariance, reach=reach
    )
    return out, is_asynchronous(g, dims), out[0].method if out else "", said + finished


#: The percentile of a run's anchor ranges taken as its longest (one gross range does not set the reach).
REACH_PERCENTILE = 99.0


def _reach(g: RangeGroup, anchors: FloatArray) -> float | None:
    """How far the run's ranges reach, m: the REACH_PERCENTILE-th percentile of its anchor ranges plus the
    anchors' largest extent (a place within that range of one anchor is at most that much farther from
    another); None without a range. No OK region may be wider (:func:`uwbswarm.pipeline.quality.
    _beyond_reach`)."""
    import numpy as np

    from uwbswarm.estimate import layout_extent

    r = g.r[np.isfinite(g.r)]
    return float(np.percentile(r, REACH_PERCENTILE)) + layout_extent(anchors) if len(r) else None


def _measured_link_prior(
    opts: SolveOptions,
    resid: FloatArray,
    g: RangeGroup,
    anchors: FloatArray,
    redundancy: float,
    fits: tuple[FloatArray, IntArray],
    dims: int,
) -> tuple[SolveOptions, list[str]]:
    """``opts`` with the per-link bias prior raised to the links' measured spread
    (:func:`uwbswarm.estimate.link_spread`) where that exceeds it, and the note saying so. The prior is a
    population's; a scene whose links read steadily apart by more (multipath, antenna offsets from the
    bodies' reference points) has fixes off by more than its floor covers: the Zhang straight flight's
    links read 0.255 m apart, and its per-fix coverage against the plan went from 40 to 68 %. With times
    the levels are taken per segment, so a level that moves with the tag counts too: one anchor of a
    4-anchor square surveyed 1 (2) m off left the EKF's and smoother's coverage at 91 / 85 % (78 / 70 %),
    nothing said; the floor at its measured 0.15 (0.25) m brings them to 99 / 99 % (98 / 98 %)."""
    import numpy as np

    from uwbswarm.estimate import LINK_SEGMENT_S, fitted_link_spread, link_spread

    link, common = bias_priors(opts)
    links = g.tag * len(anchors) + g.anchor
    spread = link_spread(resid, links, g.tag, redundancy, g.t)
    how = "steady levels" if g.t is None else f"levels (over each {LINK_SEGMENT_S:g} s)"
    from uwbswarm.solvers.mirror import track_mirror

    if dims == 3 and track_mirror(anchors, float(np.hypot(DEFAULT_SIGMA_M, link)), None) is None:
        # The steady levels fitted with the fixes' positions too: a fix absorbs much of its links' biases.
        # Not over coplanar or nearly flat anchors: there a bias common to the links is nearly the height's
        # own pattern, the levels' common part is barely determined, and the floor over 4 floor anchors
        # read 0.35 m for links 0.1 m apart.
        pos, fix = fits  # (range_fits of the residuals' fixes)
        with np.errstate(invalid="ignore", divide="ignore"):
            towards = pos - anchors[g.anchor]
            towards /= np.linalg.norm(towards, axis=1, keepdims=True)
        fitted = fitted_link_spread(resid, links, g.tag, fix, towards)
        if fitted is not None and (spread is None or fitted > spread):
            spread, how = fitted, "steady levels (fitted with the fixes' positions)"
    if spread is None or spread <= link:
        return opts, []
    source = "bias table leaves" if opts.bias_sigma_from_table else "prior"
    note = (
        f"the links' {how} scatter {spread:.3f} m about their tags' (from the per-fix residuals: link "
        f"biases, or an anchor off its surveyed place), more than the {source} {link:.3g} m per link: the "
        f"bias floor takes {spread:.3f} m (--bias-sigma sets it)"
    )
    return dataclasses.replace(opts, bias_sigma=(spread, common)), [note]


#: An anchor whose ranges scatter about their links' levels this many times the anchors' median scatter is
#: named (:func:`anchor_misfits`): the robust scale of 30 or more residuals is good to about 15 %, so well
#: placed anchors differ by well under 2x (their geometry and multipath differ). One surveyed 3 m off across
#: the tags' lines of sight scatters 7-15x (tests/pipeline/test_quality.py, tests/tracking); 1 m off, or off
#: along those lines, it stays under 2x: its error then reads mostly as its links' level, and is not named.
ANCHOR_MISFIT_RATIO = 3.0
#: Fewest residuals of an anchor for its scatter to be judged.
ANCHOR_MISFIT_MIN = 30


def anchor_misfits(resid: FloatArray, anchor: IntArray, link: IntArray, ids: IntArray) -> list[str]:
    """A note naming the anchors whose per-fix residuals (R,) m scatter far more than the others' about
    their links' levels (each link's median taken out: a steady offset is a bias, not a misplacement),
    or none. A surveyed position metres off shows so: the fits hold its ranges out or bend, and its
    residuals swing with the tag's place. Four anchors or more are needed to tell one from the rest."""
    import numpy as np
    import pandas as pd

    ok = np.isfinite(resid)
    if len(np.unique(anchor[ok])) < 4:
        return []
    frame = pd.DataFrame({"e": resid[ok], "link": link[ok], "anchor": anchor[ok]})
    frame["e"] -= frame.groupby("link")["e"].transform("median")
    mad = frame.assign(a=frame["e"].abs()).groupby("anchor")["a"].agg(["median", "size"])
    mad = mad[mad["size"] >= ANCHOR_MISFIT_MIN]
    if len(mad) < 4:
        return []
    scale = 1.4826 * mad["median"]
    ref = float(np.median(scale))
    bad = scale[scale > ANCHOR_MISFIT_RATIO * ref] if ref > 0 else scale[:0]
    if bad.empty:
        return []
    listed = ", ".join(f"{int(ids[int(m)])} ({v:.2f} m)" for m, v in bad.items())
    return [
        f"the ranges of anchor(s) {listed} scatter over {ANCHOR_MISFIT_RATIO:g}x the anchors' median "
        f"({ref:.2f} m) about their links' levels: check their surveyed positions, or what stands in their "
        "way"
    ]


def fits_own_bias(g: RangeGroup, opts: SolveOptions) -> bool:
    """Whether another step fits the ranges' biases, so that the common bias is not estimated here: the
    flight smoother (each link's offset)."""
    dims = 2 if opts.two_d else 3
    return opts.track is TrackMode.FLIGHT or flight_for_smoother(g, opts, is_asynchronous(g, dims))


def drop_short(g: RangeGroup) -> list[str]:
    """Ranges no longer than their tag's bias (tag-tag ranges: the two tags' mean) are not ranges: dropped
    from ``g``, and counted."""
    short = int((~(g.r > 0)).sum() + (~(g.inter_r > 0)).sum())
    if not short:
        return []
    keep_rows(g, g.r > 0)  # (and the tag-tag ranges above 0)
    return [f"{short} ranges at or below 0 m once their tag's bias is taken off (not used)"]


def flight_for_smoother(g: RangeGroup, opts: SolveOptions, asynchronous: bool) -> bool:
    """Whether ``--track smoother`` runs as ``--track flight`` here: snapshots without times."""
    return (
        opts.track is TrackMode.SMOOTHER
        and g.t is None
        and not asynchronous
        and not (opts.two_d or len(g.inter_r) or opts.bodies)
    )
