"""One solve pipeline: a range table (and inter-node ranges) in, estimates out, for every estimator.

:func:`solve_ranges` takes the range contract of :mod:`uwbswarm.io.tables` and returns an
:class:`uwbswarm.estimate.Estimates` per channel (or fused) and per run. What it does depends on the data:

* **Snapshots** (an ``epoch`` column, or a ``t`` column where each tag's ranges share their times, as an
  ANCHOR_FRAME0 capture gives): one fix per snapshot and tag with the per-epoch solver (``method``), or the
  joint cluster solve when tag-tag ranges are given.
* **Asynchronous ranges** (each range at its own ``t``: fewer ranges per instant than a fix needs): per-fix
  problems from time windows, the latest range of each link not older than ``max_age`` at each output
  time (``track = none``), or the per-range trackers (``ekf``, ``smoother``) of
  :mod:`uwbswarm.tracking.stream`, which use every range at its own time.
* ``flight``: the robust whole-flight smoother with self-calibrated link offsets, on snapshots.

Inter-node ranges are sorted by role: a node is an anchor when its id is in the anchors table and is not a
tag of the range table (tables such as the Zhang dataset's number tags and anchors from 1 each); a row with
one anchor node is an anchor range of the other node; a row between two anchors is an anchor-anchor range
(counted, kept for checks and calibration, not used here); the rest are tag-tag ranges. A table with a
``run`` column is solved one run at a time. Every default the data decides (output rate, window) is said
in :attr:`SolveRun.notes`:

* output rate of asynchronous input: one row per median interval between two ranges of the same link (the
  rate at which the slowest part of the problem is renewed);
* window ``max_age``: 1.5 median link intervals, so that each link is in the window once despite a jitter of
  up to half a period; or, for irregular or mixed-rate links, the age within which each link's latest range
  lies 90 % of the time (at most 5 median intervals).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray, IntArray
from uwbswarm.errors import ConfigError, DatasetError
from uwbswarm.estimate import (
    RATED_RANGE_M,
    Estimates,
    Status,
    inter_range_sigma,
    layout_extent,
    plausible_max_range,
)
from uwbswarm.io.tables import check_link_period
from uwbswarm.pipeline.calibrate import calibrate_delays, calibrates
from uwbswarm.pipeline.honest import flight_for_smoother, solve_honestly
from uwbswarm.pipeline.inputs import (
    RangeGroup,
    channel_blocks,
    check_anchor_ids,
    check_same_key,
    group_ranges,
    is_asynchronous,
    keep_rows,
    remove_biases,
    split_inter,
    stale_repeats,
)
from uwbswarm.pipeline.options import DEFAULT_MAX_GAP_S, ChannelMode, SolveOptions, TrackMode
from uwbswarm.pipeline.quality import bias_priors, table_bias_priors
from uwbswarm.solvers.window import latest_age, median_link_period

if TYPE_CHECKING:
    import pandas as pd

    from uwbswarm.coop.epochs import ClusterSolution
    from uwbswarm.io.tables import Anchors, InterRangeTable, RangeTable
    from uwbswarm.solvers.result import FixResult
    from uwbswarm.tracking.stream import RangeStream

__all__ = [
    "RATED_RANGE_M",
    "SolveRun",
    "output_times",
    "plausible_max_range",
    "rate_and_age",
    "solve_ranges",
    "unit_mismatch",
]


#: Window length in median link intervals (see the module docstring).
MAX_AGE_PERIODS = 1.5
#: ... or, where links range irregularly or at mixed rates, the age within which a link's latest range lies
#: this share of the time (:func:`uwbswarm.solvers.window.latest_age`), up to MAX_AGE_CAP_PERIODS median
#: periods: windows of 1.5 median periods held every anchor of 4 in 11 % of rows under Poisson timing, and
#: 1 of 1483 where two of four links ranged at 5 Hz and two at 25 Hz (a track then had no fix to check it);
#: now 66 % and 63 %. At 95 % jittered links with 10 % dropouts got windows of 2 periods, whose staler ranges
#: failed more residual tests; 90 % keeps them at 1.5.
WINDOW_SHARE = 0.9
MAX_AGE_CAP_PERIODS = 5.0
#: Distinct known heights of a 2-D per-fix solve up to which each height is solved exactly on its own; more
#: (a barometer's heights) are solved at once on horizontal distances (see ``_fixes_projected``).
MAX_HEIGHT_LEVELS = 16


@dataclass(frozen=True, slots=True)
class SolveRun:
    """What :func:`solve_ranges` returns.

    Attributes
    ----------
    estimates : list of Estimates
        One per channel (``channels = each``) or one fused, per run.
    runs : list
        The ``run`` value of each estimates (None without a run column).
    method : str
    key : {"t", "epoch"}
    asynchronous : bool
    notes : list of str
        Defaults derived from the data, and warnings, as sentences for the summary.
    counts : dict of str to int
        Ranges read, used, invalid, merged duplicates, inter-node rows by kind.
    """

    estimates: list[Estimates]
    runs: list[object]
    method: str
    key: str
    asynchronous: bool
    notes: list[str] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)

    def to_frame(self) -> pd.DataFrame:
        """The estimate table of every run and channel (``run`` and ``channel`` columns when they vary)."""
        import pandas as pd

        with_channel = any(e.channel is not None for e in self.estimates)
        frames = []
        for est, run in zip(self.estimates, self.runs, strict=True):
            f = est.to_frame(with_channel=with_channel)
            if run is not None:
                f.insert(0, "run", run)
            frames.append(f)
        out = pd.concat(frames, ignore_index=True)
        keys = (["run"] if "run" in out.columns else []) + [self.key, "tag_id"]
        keys += ["channel"] if with_channel else []
        return out.sort_values(keys, kind="stable").reset_index(drop=True)

    def status_counts(self) -> dict[str, int]:
        """Estimates per status name, over every run and channel."""
        out: dict[str, int] = {}
        for est in self.estimates:
            for name, n in est.status_counts().items():
                out[name] = out.get(name, 0) + n
        return out


def solve_ranges(
    anchors: Anchors,
    ranges: RangeTable | None,
    inter: InterRangeTable | None = None,
    options: SolveOptions | None = None,
    *,
    source: str = "ranges",
    inter_source: str = "inter-node ranges",
    anchors_source: str = "the anchors table",
) -> SolveRun:
    """Estimates of every tag from a range table (see the module docstring).

    Parameters
    ----------
    anchors : Anchors
    ranges : RangeTable or None
        Anchor-tag ranges; None when every range is in ``inter``.
    inter : InterRangeTable, optional
        Inter-node ranges (tag-tag, anchor-tag, anchor-anchor).
    options : SolveOptions, optional
    source, inter_source, anchors_source : str
        Names of the inputs in error messages (their paths).

    Returns
    -------
    SolveRun
    """
    import pandas as pd

    opts = SolveOptions() if options is None else options
    if ranges is None and inter is None:
        raise ConfigError("nothing to solve: give anchor ranges, inter-node ranges, or both")
    if (ranges is None or not len(ranges.frame)) and (inter is None or not len(inter.frame)):
        empty = " and ".join(n for t, n in ((ranges, source), (inter, inter_source)) if t is not None)
        raise DatasetError(f"{empty}: no ranges (the table holds no rows)")
    counts: dict[str, int] = {}
    notes: list[str] = []
    opts = _default_side(anchors, opts, notes)
    notes.extend(_layout_notes(anchors, opts))
    max_range = opts.max_range if opts.max_range is not None else plausible_max_range(anchors.positions)
    frame = ranges.frame if ranges is not None else None
    merged = (ranges.merged if ranges is not None else 0) + (inter.merged if inter is not None else 0)
    if merged:
        counts["duplicate rows merged"] = merged
    tag_tag = None
    anchor_pairs = None
    if inter is not None:
        tag_ids = (
            np.unique(frame["tag_id"].to_numpy(np.int64)) if frame is not None else np.zeros(0, np.int64)
        )
        extra, tag_tag, anchor_pairs = split_inter(inter.frame, np.setdiff1d(anchors.ids, tag_ids))
        if len(anchor_pairs):
            counts["anchor-anchor ranges (calibration only)"] = len(anchor_pairs)
        if len(extra):
            counts["anchor-tag ranges among the inter-node ranges"] = len(extra)
            frame = extra if frame is None else pd.concat([frame, extra], ignore_index=True)
        if frame is not None and tag_tag is not None:
            check_same_key(frame, tag_tag, source, inter_source)
    if frame is None:
        assert inter is not None  # one of the two is given (checked above)
        nodes = np.union1d(inter.frame["node_a"].to_numpy(np.int64), inter.frame["node_b"].to_numpy(np.int64))
        if np.isin(nodes, anchors.ids).all():
            listed = ", ".join(map(str, nodes.tolist()))
            raise ConfigError(
                f"{inter_source}: every node of the ranges ({listed}) is in the anchors table "
                f"{anchors_source}, so no node is a tag: list only the anchors there (the nodes not listed "
                "are the tags)"
            )
        raise ConfigError(f"{inter_source}: no range involves an anchor of the anchors table")
    check_anchor_ids(frame, anchors, source, anchors_source)
    silent = np.setdiff1d(anchors.ids, frame["anchor_id"].to_numpy(np.int64))
    if len(silent):
        # An anchor no tag ranges: out of reach, or a mistyped id (a node then solved as a tag).
        notes.append(
            f"anchors {', '.join(map(str, silent.tolist()))} of {anchors_source} have no ranges to a tag "
            "(out of reach, or ids that do not match the ranges')"
        )
    if opts.biases is not None:
        frame, tag_tag, anchor_pairs, opts = _with_bias_table(
            frame, tag_tag, anchor_pairs, anchors, opts, notes
        )
    notes.extend(unit_mismatch(frame["range_m"].to_numpy(np.float64), anchors.positions, anchors_source))
    key = "epoch" if "epoch" in frame.columns else "t"
    if opts.height_column and "height" not in frame.columns:
        where = source if ranges is not None else inter_source
        raise ConfigError(f"{where}: --2d without --height needs a 'height' column (m)")
    runs = [None] if "run" not in frame.columns else list(pd.unique(frame["run"]))
    estimates: list[Estimates] = []
    labels: list[object] = []
    asynchronous = False
    method = ""
    for run in runs:
        part = frame if run is None else frame[frame["run"] == run]
        # What an error names: the table, and its run when it holds several.
        where = source if ranges is not None else inter_source
        where += "" if run is None or len(runs) < 2 else f" (run {run})"
        tt = None
        if tag_tag is not None:
            tt = tag_tag if run is None or "run" not in tag_tag.columns else tag_tag[tag_tag["run"] == run]
        pairs = None
        if anchor_pairs is not None and len(anchor_pairs):
            in_run = run is None or "run" not in anchor_pairs.columns
            pairs = anchor_pairs if in_run else anchor_pairs[anchor_pairs["run"] == run]
        group, tags = group_ranges(part, tt, anchors, key, opts, pairs)
        if group.key == "t" and group.t is not None:  # times that time the solve, not epoch snapshots
            check_time_unit(group.t, group.tag * len(anchors.ids) + group.anchor, opts, where)
        counts["ranges"] = counts.get("ranges", 0) + len(part)
        gross = np.isfinite(group.r) & (group.r > max_range)  # as read, before a stated --tag-bias
        valid = np.isfinite(group.r) & (group.r > 0)
        valid_inter = np.isfinite(group.inter_r) & (group.inter_r > 0)
        group.r = group.r - (opts.tag_bias or 0.0)  # a stated --tag-bias; else it is estimated
        group.inter_r = group.inter_r - (opts.tag_bias or 0.0)  # alike radios: a tag-tag range's too
        bad = ~(np.isfinite(group.r) & (group.r > 0))
        bad_inter = int((~(np.isfinite(group.inter_r) & (group.inter_r > 0))).sum())  # dropped by keep_rows
        for name, n_bad in (
            ("invalid ranges (NaN, inf, <= 0; not used)", int((~valid).sum() + (~valid_inter).sum())),
            (
                f"ranges at or below 0 m once --tag-bias {opts.tag_bias or 0.0:g} m is taken off (not used)",
                int((bad & valid).sum() + (valid_inter & ~(group.inter_r > 0)).sum()),
            ),
        ):
            if n_bad:
                counts[name] = counts.get(name, 0) + n_bad
        if len(group.inter_r):
            counts["tag-tag ranges"] = counts.get("tag-tag ranges", 0) + len(group.inter_r) - bad_inter
        gross &= ~bad
        usable = int((~bad).sum())
        if opts.max_range is None and gross.sum() > UNIT_MISMATCH_GROSS_FRACTION * usable:
            raise DatasetError(
                f"{where}: {int(gross.sum())} of {usable} ranges lie beyond the plausible maximum "
                f"{max_range:.0f} m, the rated range plus the extent of the anchors of {anchors_source} "
                f"(median range {float(np.median(group.r[~bad])):.4g} m: ranges in cm or mm, against anchors "
                "in m?): state both in metres"
            )
        if gross.any():
            name = f"ranges beyond the plausible maximum {max_range:.0f} m (not used)"
            counts[name] = counts.get(name, 0) + int(gross.sum())
        keep_rows(group, ~(bad | gross))
        stale = stale_repeats(group)
        if stale.any():
            name = "stale repeats (a range equal to the link's previous one while the tag moved; not used)"
            counts[name] = counts.get(name, 0) + int(stale.sum())
            keep_rows(group, ~stale)
        if not len(group.r):
            why = "; ".join(f"{v} {k}" for k, v in counts.items() if "not used" in k)
            short = max_range < layout_extent(anchors.positions)
            hint = " (--max-range is below the anchors' own extent)" if short else ""
            raise DatasetError(f"{where}: no anchor range is left to solve with: {why}{hint}")
        out, asynchronous, method, said = solve_honestly(
            group, tags, anchors, opts, notes, _solve_group, where
        )
        notes.extend(said)
        estimates.extend(out)
        labels.extend([run] * len(out))
    if len(runs) > 1:
        notes.append(f"{len(runs)} runs solved one at a time (column 'run')")
    return SolveRun(estimates, labels, method, key, asynchronous, _unique(notes), counts)


def check_time_unit(t: FloatArray, links: IntArray, opts: SolveOptions, where: str) -> None:
    """Ranges at times ``t`` (s) on ``links`` whose times read in a unit finer than seconds are an error
    (:func:`uwbswarm.io.tables.check_link_period`), unless ``--rate`` or ``--at`` with ``--max-age`` state
    the timing (the fixed and the moving anchors' windowed solves)."""
    stated = (opts.rate is not None or opts.at is not None) and opts.max_age is not None
    if not stated:
        check_link_period(median_link_period(t, links), where, "--rate and --max-age")


def _with_bias_table(
    frame: pd.DataFrame,
    tag_tag: pd.DataFrame | None,
    anchor_pairs: pd.DataFrame | None,
    anchors: Anchors,
    opts: SolveOptions,
    notes: list[str],
) -> tuple[pd.DataFrame, pd.DataFrame | None, pd.DataFrame | None, SolveOptions]:
    """The ranges with ``opts.biases``' offsets removed, the options with the priors the table leaves
    (:func:`table_bias_priors`, unless stated), and what was used said in ``notes``."""
    b = opts.biases
    assert b is not None
    tag_ids = np.unique(frame["tag_id"].to_numpy(np.int64))
    frame, tag_tag, anchor_pairs = remove_biases(b, frame, tag_tag, anchor_pairs, anchors.ids)
    if opts.bias_sigma is None:
        opts = dataclasses.replace(
            opts, bias_sigma=table_bias_priors(b, anchors.ids, tag_ids), bias_sigma_from_table=True
        )
    nodes = np.union1d(anchors.ids, tag_ids).astype(np.float64)
    # A row names no node, or nodes of the solve (a tag-tag row's tag is in the inter-node table).
    known = (np.isnan(b.anchor) | np.isin(b.anchor, nodes)) & (np.isnan(b.tag) | np.isin(b.tag, nodes))
    kept = ~b.measured()
    removed = f"range offsets removed: {int((known & ~kept).sum())} rows of the bias table"
    if kept.any():
        removed += f"; {int(kept.sum())} rows a calibration kept at its prior (those radios: the priors)"
    if (~known).any():
        removed += f"; {int((~known).sum())} rows of nodes not in these ranges (not used)"
    notes.append(removed)
    if b.has_channels and "channel" not in frame.columns:
        notes.append("the ranges have no channel column: the bias table's per-channel rows were not used")
    return frame, tag_tag, anchor_pairs, opts


#: A survey whose closest two anchors lie this many times the longest range apart, or more, is in other units
#: than the ranges: a place within the longest range of one anchor is then at least 9x that from any other,
#: which no layout of a tag among its anchors has (anchors in cm against ranges in m read 41x on the Zhang
#: flights). Below it, a tag may still follow one anchor at a time (a corridor), and it is only said.
UNIT_MISMATCH_RATIO = 10.0


#: More than this fraction of the usable ranges beyond the plausible maximum is a unit slip (ranges in cm or
#: mm, the anchors in m: 6694 of 6720 on the Zhang straight flight in cm), not gross ranges, which stay
#: dropped and counted. Only the default maximum is held to it: a stated ``max_range`` is the user's.
UNIT_MISMATCH_GROSS_FRACTION = 0.5


def unit_mismatch(r: FloatArray, anchors: FloatArray, anchors_source: str) -> list[str]:
    """A note when no range reaches two anchors at once: a tag r_i and r_j from two anchors d apart has
    r_i + r_j >= d, so with every range shorter than half the closest pair's distance no place is near
    two anchors (a track may still follow one anchor at a time, so this is said, not refused here; the
    noise scale such ranges measure usually stops the solve after, :data:`uwbswarm.estimate.MAX_SIGMA_M`,
    unless ``--sigma`` states one). Anchors in
    millimetres or centimetres against ranges in metres read so; :data:`UNIT_MISMATCH_RATIO` times apart
    or more, that is an error (DatasetError)."""
    ok = r[np.isfinite(r) & (r > 0)]
    if len(anchors) < 2 or not len(ok):
        return []
    d = np.linalg.norm(anchors[:, None] - anchors[None], axis=-1)[np.triu_indices(len(anchors), 1)]
    closest, longest = float(d.min()), float(ok.max())
    if 2.0 * longest >= closest:
        return []
    said = (
        f"no range reaches two anchors at once: the longest is {longest:.3g} m, and the closest two anchors "
        f"of {anchors_source} are {closest:.3g} m apart (anchors in mm or cm, against ranges in m?)"
    )
    if closest >= UNIT_MISMATCH_RATIO * longest:
        raise DatasetError(f"{said}; {closest / longest:.0f}x apart: state both in metres")
    return [said]


#: Mean anchor height (m, the anchors table's z) above which the default side's note asks whether they hang
#: from a ceiling: above head height (2 m) a floor-standing plate or tripod is rare.
CEILING_Z_M = 2.0


def _default_side(anchors: Anchors, opts: SolveOptions, notes: list[str]) -> SolveOptions:
    """With every anchor in one horizontal plane and no ``side`` given, tags are taken above it
    (:func:`uwbswarm.solvers.mirror.default_side`); said in the notes, and ``side`` overrides it (said
    too: nothing in the ranges checks it)."""
    from uwbswarm.solvers.mirror import Side, default_side

    if opts.side is not None and not opts.two_d and default_side(anchors.positions) is not None:
        # A stated side decides every mirror of this layout, and the ranges cannot check it: say so.
        notes.append(
            f"all anchors lie in one horizontal plane: tags are taken {Side.parse(opts.side).value} it, as "
            "--side states (the ranges cannot tell the sides apart)"
        )
        return opts
    if opts.side is not None or opts.two_d or default_side(anchors.positions) is None:
        return opts
    height = float(np.mean(anchors.positions[:, 2]))
    # Anchors well above a person's reach hang from a ceiling or a mast more often than they lie on a floor.
    high = (
        f" (they are at z = {height:.2f} m: on a ceiling, give --side below)" if height > CEILING_Z_M else ""
    )
    notes.append(
        f"all anchors lie in one horizontal plane: tags are taken above it (--side below overrides){high}"
    )
    return dataclasses.replace(opts, side="above")


def _layout_notes(anchors: Anchors, opts: SolveOptions) -> list[str]:
    """What the anchors' layout alone leaves undetermined, said before any estimate: too few anchors for
    a fix, or anchors near one line (:func:`uwbswarm.geometry.anchors.near_line`), which no side prior
    resolves."""
    from uwbswarm.geometry.anchors import near_line

    dims = 2 if opts.two_d else 3
    n = len(anchors.ids)
    line = near_line(anchors.positions[:, :dims]) if n > 2 else None
    if line is not None:
        what = "mirror across it" if dims == 2 else "circle of places about it"
        return [
            f"the anchors lie within {line[1]:.2f} m of one line {line[0]:.1f} m long: a tag's {what} fits "
            "the ranges about as well, which no side or height prior resolves; place an anchor off the line"
        ]
    if n <= dims:
        known = (
            " --2d with --height H (or a 'height' column) for tags at a known height, or" if dims == 3 else ""
        )
        return [
            f"{n} anchors: a {dims}-D fix needs {dims + 1} ranges, so no estimate is placed from these "
            f"alone; give{known} add an anchor"
        ]
    return []


def _unique(notes: list[str]) -> list[str]:
    return list(dict.fromkeys(notes))


def _solve_group(
    g: RangeGroup, tags: IntArray, anchors: Anchors, opts: SolveOptions, notes: list[str]
) -> tuple[list[Estimates], bool, str]:
    from uwbswarm.solvers import DEFAULT_SIGMA_M

    sigma = DEFAULT_SIGMA_M if opts.sigma is None else opts.sigma
    dims = 2 if opts.two_d else 3
    asynchronous = is_asynchronous(g, dims)
    out: list[Estimates] = []
    if opts.bodies and (opts.track is TrackMode.FLIGHT or len(g.inter_r) or opts.two_d):
        raise ConfigError("--pose supports neither --track flight, inter-tag ranges nor --2d")
    if flight_for_smoother(g, opts, asynchronous):
        # Snapshots without times (a waypoint survey such as the Zhang 2025 flights): a motion model in
        # seconds has no time to run on (epoch n taken at n s put its fixes 1-2 m off there), and the
        # whole-flight smoother of snapshots is the smoother that fits them.
        notes.append(
            "the ranges are snapshots without times (epochs): --track smoother smooths them as --track "
            "flight does (robust whole-flight smoother with link offsets); give a 't' column for EKF + RTS"
        )
        opts = dataclasses.replace(opts, track=TrackMode.FLIGHT)
    if opts.track is TrackMode.FLIGHT:
        if asynchronous:
            raise ConfigError(
                "--track flight smooths snapshots (one range per anchor per epoch); these ranges come at "
                "their own times: use --track smoother"
            )
        if opts.two_d or len(g.inter_r):
            raise ConfigError("--track flight supports neither --2d nor inter-tag ranges")
    if opts.q is not None and opts.track in (TrackMode.NONE, TrackMode.FLIGHT):
        notes.append(
            f"--q is the process noise of --track ekf|smoother; --track {opts.track.value} does not use it"
        )
    if opts.max_gap != DEFAULT_MAX_GAP_S and opts.track in (TrackMode.NONE, TrackMode.FLIGHT):
        notes.append(
            f"--max-gap restarts a track of --track ekf|smoother; --track {opts.track.value} does not use it"
        )
    if opts.channels is ChannelMode.EACH and g.channel is None:
        notes.append("--channels each: the ranges have no channel column, so there is one channel")
    windows = opts.rate is not None or opts.max_age is not None
    if not asynchronous and opts.track in (TrackMode.NONE, TrackMode.FLIGHT) and windows:
        notes.append(
            "--rate / --window / --max-age shape the time windows of ranges at their own times; these are "
            "snapshots, one "
            + ("fix" if opts.track is TrackMode.NONE else "smoothed place")
            + " per epoch: not used"
        )
    for channel, rows, col, copies in channel_blocks(g, opts.channels, len(anchors.ids)):
        block_anchors = np.tile(anchors.positions, (copies, 1))
        if opts.track in (TrackMode.EKF, TrackMode.SMOOTHER):
            est = _track(g, rows, col, block_anchors, tags, opts, sigma, asynchronous, notes)
            if opts.bodies:
                from uwbswarm.pipeline.pose import poses_from_tracks

                est = poses_from_tracks(est, list(opts.bodies), opts.dof)
        elif asynchronous:
            est = _windowed(g, rows, col, block_anchors, tags, opts, sigma, notes)
        else:
            est = _snapshots(g, rows, col, block_anchors, tags, opts, sigma, anchors.positions, notes)
        out.append(_with_channel(est, channel))
    return out, asynchronous, out[0].method if out else ""


def _with_channel(est: Estimates, channel: int | None) -> Estimates:
    return dataclasses.replace(est, channel=channel)


def rate_and_age(t: FloatArray, links: IntArray, opts: SolveOptions, notes: list[str]) -> tuple[float, float]:
    """(output period, window max age), from the options or the measured link period."""
    period = median_link_period(t, links)
    if period is None and ((opts.rate is None and opts.at is None) or opts.max_age is None):
        raise ConfigError("cannot derive an output rate: no link has two ranges; give --rate and --max-age")
    if opts.at is not None:
        out_period = 0.0  # the output times are given
    elif opts.rate is not None:
        out_period = 1.0 / opts.rate
    else:
        out_period = float(period)  # type: ignore[arg-type]
        slow = " (slow for UWB ranging: is t in seconds?)" if out_period > 1.0 else ""
        notes.append(
            f"output rate {1.0 / out_period:.4g} Hz "
            f"(one row per median link period, {out_period * 1e3:.1f} ms){slow}"
        )
    if opts.max_age is not None:
        max_age = opts.max_age
    else:
        assert period is not None  # (checked above)
        max_age = MAX_AGE_PERIODS * period
        held = latest_age(t, links, WINDOW_SHARE, MAX_AGE_CAP_PERIODS * period)
        if held is not None and held > max_age:
            max_age = held
            notes.append(
                f"window max age {max_age * 1e3:.0f} ms (each link's latest range that young "
                f"{WINDOW_SHARE:.0%} of the time: irregular or mixed link rates)"
            )
        else:
            notes.append(f"window max age {max_age * 1e3:.0f} ms ({MAX_AGE_PERIODS} median link periods)")
    return out_period, max_age


def output_times(t: FloatArray, period: float, opts: SolveOptions) -> FloatArray:
    if opts.at is not None:
        return np.sort(np.asarray(opts.at, dtype=np.float64))
    if len(t) == 0:
        return np.zeros(0)
    start, stop = float(t.min()), float(t.max())
    n = int(np.floor((stop - start) / period + 1e-9)) + 1
    return np.asarray(start + period * np.arange(n), dtype=np.float64)


def _fixes(
    anchors: FloatArray,
    ranges: FloatArray,
    heights: FloatArray | None,
    opts: SolveOptions,
    sigma: float,
    notes: list[str] | None = None,
) -> tuple[FloatArray, FloatArray, IntArray, IntArray, str]:
    """Per-fix solve of (N, K, M) ranges; with known heights (N, K) one solve per distinct height. Each
    solve's fixes of little redundancy have their other minimum looked for (:func:`_settled`), and what it
    found is said in ``notes``."""
    from uwbswarm.solvers import solve

    found = [0, 0, 0, 0]
    if heights is None:
        fix = _settled(
            anchors,
            ranges,
            solve(anchors, ranges, method=opts.method, sigma=sigma, height=opts.height),
            opts,
            sigma,
            opts.height,
            found,
        )
        _say_minima(found, notes)
        return fix.positions, fix.covariance, fix.n_used, fix.status, fix.method
    n, k = ranges.shape[:2]
    levels = np.unique(heights[np.isfinite(heights)])
    if len(levels) > MAX_HEIGHT_LEVELS:
        out = _fixes_projected(anchors, ranges, heights, opts, sigma, found)
        _say_minima(found, notes)
        return out
    pos = np.full((n, k, 3), np.nan)
    cov = np.full((n, k, 3, 3), np.nan)
    used = np.zeros((n, k), np.int64)
    status = np.full((n, k), int(Status.TOO_FEW_RANGES), np.int64)
    name = str(opts.method)
    for h in levels:
        sel = heights == h
        fix = solve(anchors, ranges[sel], method=opts.method, sigma=sigma, height=float(h))
        fix = _settled(anchors, ranges[sel], fix, opts, sigma, float(h), found)
        pos[sel], cov[sel], used[sel], status[sel], name = (
            fix.positions,
            fix.covariance,
            fix.n_used,
            fix.status,
            fix.method,
        )
    _say_minima(found, notes)
    return pos, cov, used, status, name


def _settled(
    anchors: FloatArray,
    ranges: FloatArray,
    fix: FixResult,
    opts: SolveOptions,
    sigma: float | FloatArray,
    height: float | None,
    found: list[int],
) -> FixResult:
    """``fix`` with the side prior applied to the AMBIGUOUS fixes of coplanar anchors, then settled
    (:func:`uwbswarm.solvers.minima.settle`): a fix of little redundancy moved to its other minimum where
    that fits better and AMBIGUOUS where no range tells the two apart, and every covariance widened to
    its cost's profile along the weakest direction. A side prior of the layout (stated, or the default
    over a nearly flat horizontal one) rules out places on its other side. ``found`` counts the fixes
    moved, made AMBIGUOUS, widened and made ILL_CONDITIONED."""
    from uwbswarm.solvers.minima import SidePrior, settle
    from uwbswarm.solvers.mirror import resolve_side

    placed = None
    if opts.side is not None and not opts.two_d:
        # Fixes over coplanar anchors of their own: the side prior places them, and their mirror across
        # those anchors is no other minimum to look for.
        placed = fix.status == Status.AMBIGUOUS
        pos, status = resolve_side(anchors, fix.positions, fix.status, fix.used, opts.side)
        fix = dataclasses.replace(fix, positions=pos, status=status)
    prior = None
    if height is None:
        prior = SidePrior.of_layout(anchors, float(np.hypot(sigma, bias_priors(opts)[0])), opts.side)
    got = settle(anchors, ranges, fix, sigma, height, prior, placed)
    for i, count in enumerate((got.moved, got.ambiguous, got.widened, got.unbounded)):
        found[i] += count
    return got.fix


def _say_minima(found: list[int], notes: list[str] | None) -> None:
    """What :func:`_settled` did, in ``notes``."""
    moved, ambiguous, _, unbounded = found  # most covariances widen a little: not said
    if notes is None:
        return
    if moved:
        notes.append(
            f"{moved} fixes moved to the other place that fits their ranges better (few ranges beyond the "
            "minimum: Gauss-Newton had ended in the other valley)"
        )
    if ambiguous:
        notes.append(
            f"{ambiguous} fixes AMBIGUOUS: another place fits their ranges nearly as well (one or two ranges "
            "beyond the minimum, to anchors near the plane of three others); more anchors heard, or a "
            "track (--track ekf|smoother), resolve it"
        )
    if unbounded:
        notes.append(
            f"{unbounded} fixes ILL_CONDITIONED: the 95 % region of their ranges' cost runs past "
            "4x the covariance's reach along their weakest direction"
        )


def _fixes_projected(
    anchors: FloatArray,
    ranges: FloatArray,
    heights: FloatArray,
    opts: SolveOptions,
    sigma: float,
    found: list[int],
) -> tuple[FloatArray, FloatArray, IntArray, IntArray, str]:
    """2-D fixes with a known height per fix in one batched solve.

    With the height h known, a range r to anchor a carries the horizontal distance
    ``rho = sqrt(r² - (h - a_z)²)`` to the anchor's foot point; to first order its noise is ``sigma r / rho``.
    Solving the horizontal problem (anchors at z = 0, height 0) with those sigmas is the 2-D fix of every
    row at once, whatever its height (a loop over distinct heights would call the solver once per fix);
    its fixes are settled as the others (:func:`_settled`; ``found`` counts).
    """
    from uwbswarm.solvers import solve

    dz = heights[..., None] - anchors[:, 2]
    with np.errstate(invalid="ignore"):
        rho2 = ranges**2 - dz**2
        rho = np.where(rho2 > 0, np.sqrt(np.where(rho2 > 0, rho2, 0.0)), np.nan)
        sig = np.where(np.isfinite(rho), sigma * ranges / np.maximum(rho, 1e-3), sigma)
    flat = np.column_stack([anchors[:, :2], np.zeros(len(anchors))])
    fix = solve(flat, rho, method=opts.method, sigma=sig, height=0.0)
    fix = _settled(flat, rho, fix, dataclasses.replace(opts, side=None), sig, 0.0, found)
    pos = fix.positions.copy()
    pos[..., 2] = np.where(np.isfinite(pos[..., 0]), heights, np.nan)
    return pos, fix.covariance, fix.n_used, fix.status, fix.method


def _snapshots(
    g: RangeGroup,
    rows: npt.NDArray[np.bool_],
    col: IntArray,
    block_anchors: FloatArray,
    tags: IntArray,
    opts: SolveOptions,
    sigma: float,
    base_anchors: FloatArray,
    notes: list[str],
) -> Estimates:
    keys = np.unique(g.key_values)
    n, k = len(keys), len(tags)
    ti = np.searchsorted(keys, g.key_values[rows])
    dense = np.full((n, k, len(block_anchors)), np.nan)
    dense[ti, g.tag[rows], col[rows]] = g.r[rows]
    heights = None
    if g.height is not None:
        heights = np.full((n, k), np.nan)
        heights[ti, g.tag[rows]] = g.height[rows]
    if opts.track is TrackMode.FLIGHT:
        from uwbswarm.tracking import DEFAULT_Q, track_flight

        times = keys if g.t is None else _snapshot_times(g, keys)
        # A tag without an epoch of 4 ranges has no fix to start its track from: its rows say so, and the
        # other tags are smoothed (one such tag stopped the whole solve).
        started = (np.isfinite(dense).sum(axis=2) >= 4).any(axis=0)
        out = Estimates(
            g.key,
            keys,
            tags,
            np.full((n, k, 3), np.nan),
            np.full((n, k, 3, 3), np.nan),
            np.isfinite(dense).sum(axis=2).astype(np.int64),
            np.full((n, k), int(Status.TOO_FEW_RANGES), np.int64),
            np.full((n, k, 3), np.nan),
            None,
            "flight",
        )
        if not started.any():
            return out
        # The stale repeats are out already (stale_repeats, which keeps a tag's chance repeats at rest): the
        # smoother's own rule would drop those too.
        flight = track_flight(base_anchors, dense[:, started], times, drop_stale=False)
        if flight.q > DEFAULT_Q:
            notes.append(
                "the flight smoother's motion prior contradicted the ranges (the tags move more between "
                f"epochs than it allows): relaxed to q = {flight.q:g}; per-epoch fixes (--track none) may "
                "suit these points better"
            )
        tracked = flight.to_estimates(keys, tags[started], g.key)
        if started.all():
            return tracked
        for name in ("positions", "covariance", "n_ranges", "status", "velocities"):
            part = getattr(tracked, name)
            if part is not None:
                getattr(out, name)[:, started] = part
        notes.append(
            f"tags {tags[~started].tolist()} never have 4 ranges in one epoch: no track to start (their rows "
            "TOO_FEW_RANGES)"
        )
        return dataclasses.replace(out, method=tracked.method)
    if len(g.inter_r):
        from uwbswarm.coop import solve_cluster_epochs

        inter = np.full((n, k, k), np.nan)
        ii = np.searchsorted(keys, g.inter_key)
        ok = (ii < n) & (keys[np.clip(ii, 0, n - 1)] == g.inter_key)
        inter[ii[ok], g.inter_a[ok], g.inter_b[ok]] = g.inter_r[ok]
        inter[ii[ok], g.inter_b[ok], g.inter_a[ok]] = g.inter_r[ok]
        known = _known_heights(heights, opts)
        floor = _cluster_floor(opts)
        sol = solve_cluster_epochs(block_anchors, dense, inter, sigma=sigma, heights=known, bias_sigma=floor)
        return sol.to_estimates(keys, tags, g.key)
    if opts.bodies:
        from uwbswarm.pipeline.pose import poses_from_ranges

        return poses_from_ranges(g.key, keys, block_anchors, dense, tags, list(opts.bodies), opts.dof, sigma)
    pos, cov, used, status, name = _fixes(block_anchors, dense, heights, opts, sigma, notes)
    return Estimates(
        g.key, keys, tags, pos, cov, used.astype(np.int64), status.astype(np.int64), None, None, name
    )


def _bias_deviations(opts: SolveOptions) -> tuple[float, float | FloatArray]:
    """The bias deviations per link, and each tag's common: its estimate's deviation where its bias was
    estimated (``opts.tag_bias_sigma``), else the prior."""
    link, common = bias_priors(opts)
    return link, common if opts.tag_bias_sigma is None else np.asarray(opts.tag_bias_sigma, dtype=np.float64)


def _cluster_floor(opts: SolveOptions) -> tuple[float, float | FloatArray] | None:
    """The bias deviations a joint solve adds to its covariances through the joint geometry
    (:func:`_bias_deviations`), or None when there are none.
    :func:`uwbswarm.pipeline.quality.finish_quality` then adds none of its own to joint fixes."""
    link, per_tag = _bias_deviations(opts)
    if link <= 0 and not np.any(np.asarray(per_tag) > 0):
        return None
    return link, per_tag


def _inter_sigma(opts: SolveOptions, sigma: float) -> float:
    """The deviation the trackers give a tag-tag range (:func:`uwbswarm.estimate.inter_range_sigma`), at
    the bias deviations of :func:`_bias_deviations`."""
    return inter_range_sigma(sigma, *_bias_deviations(opts))


def _known_heights(heights: FloatArray | None, opts: SolveOptions) -> FloatArray | float | None:
    """The heights a joint solve holds its tags at: the table's column, else ``--height``; None in 3-D."""
    if not opts.two_d:
        return None
    return heights if heights is not None else opts.height


def _snapshot_times(g: RangeGroup, keys: FloatArray) -> FloatArray:
    """Time of each epoch: the latest range time in it (every range of the epoch is then in the past)."""
    assert g.t is not None
    out = np.full(len(keys), -np.inf)
    np.maximum.at(out, np.searchsorted(keys, g.key_values), g.t)
    return out


def _joint_window(
    g: RangeGroup,
    rows: npt.NDArray[np.bool_],
    col: IntArray,
    block_anchors: FloatArray,
    k: int,
    opts: SolveOptions,
    sigma: float,
    out_t: FloatArray,
    max_age: float,
) -> ClusterSolution:
    """Joint (cluster) fixes of the K tags at ``out_t`` from the latest anchor and tag-tag range of each
    link within ``max_age``: the windowed cooperative solve, and the starts of tracks no tag's own anchor
    ranges can give (:func:`_cluster_starts`)."""
    from uwbswarm.coop import solve_cluster_epochs
    from uwbswarm.solvers.window import latest_in_window

    assert g.t is not None and g.inter_t is not None
    mc = len(block_anchors)
    t, links = g.t[rows], g.tag[rows] * mc + col[rows]
    snap = latest_in_window(t, links, g.r[rows], out_t, k * mc, max_age).reshape(len(out_t), k, mc)
    heights = None
    if g.height is not None:
        heights = latest_in_window(t, g.tag[rows], g.height[rows], out_t, k, 1e9).reshape(len(out_t), k)
    il = g.inter_a * k + g.inter_b
    inter = latest_in_window(g.inter_t, il, g.inter_r, out_t, k * k, max_age).reshape(len(out_t), k, k)
    inter = np.fmin(inter, np.swapaxes(inter, 1, 2))
    known = _known_heights(heights, opts)
    return solve_cluster_epochs(
        block_anchors, snap, inter, sigma=sigma, heights=known, bias_sigma=_cluster_floor(opts)
    )


def _windowed(
    g: RangeGroup,
    rows: npt.NDArray[np.bool_],
    col: IntArray,
    block_anchors: FloatArray,
    tags: IntArray,
    opts: SolveOptions,
    sigma: float,
    notes: list[str],
) -> Estimates:
    from uwbswarm.solvers.window import latest_in_window

    assert g.t is not None
    k, mc = len(tags), len(block_anchors)
    t, links = g.t[rows], g.tag[rows] * mc + col[rows]
    period, max_age = rate_and_age(t, links, opts, notes)
    out_t = output_times(t, period, opts)
    if len(g.inter_r):
        sol = _joint_window(g, rows, col, block_anchors, k, opts, sigma, out_t, max_age)
        return sol.to_estimates(out_t, tags, "t", method="cooperative-window")
    snap = latest_in_window(t, links, g.r[rows], out_t, k * mc, max_age).reshape(len(out_t), k, mc)
    heights = None
    if g.height is not None:
        h = latest_in_window(t, g.tag[rows], g.height[rows], out_t, k, 1e9)
        heights = h.reshape(len(out_t), k)
    if opts.bodies:
        from uwbswarm.pipeline.pose import poses_from_ranges

        return poses_from_ranges("t", out_t, block_anchors, snap, tags, list(opts.bodies), opts.dof, sigma)
    pos, cov, used, status, name = _fixes(block_anchors, snap, heights, opts, sigma, notes)
    if opts.max_age is None:
        notes.extend(_slow_links(t, links, status, max_age))
    return Estimates(
        "t",
        out_t,
        tags,
        pos,
        cov,
        used.astype(np.int64),
        status.astype(np.int64),
        None,
        None,
        f"{name}-window",
    )


#: Share of a windowed solve's rows TOO_FEW_RANGES beyond which its slow links are named.
SLOW_LINKS_SHARE = 0.1


def _slow_links(t: FloatArray, links: IntArray, status: IntArray, max_age: float) -> list[str]:
    """A note when many windows lack ranges because some links range less often than the default window's
    max age (1.5 median link periods, so the slower links of a mixed-rate run miss most windows: 1479 of
    2656 rows TOO_FEW_RANGES); nothing otherwise."""
    few = int(np.sum(status == Status.TOO_FEW_RANGES))
    if few <= SLOW_LINKS_SHARE * status.size:
        return []
    order = np.lexsort((t, links))
    ts, ls = t[order], links[order]
    same = ls[1:] == ls[:-1]
    gap, owner = np.diff(ts)[same], ls[1:][same]
    ids, inv = np.unique(owner, return_inverse=True)
    period = np.array([np.median(gap[inv == i]) for i in range(len(ids))])
    slow = period > max_age
    if not slow.any():
        return []
    lo, hi = 1e3 * float(period[slow].min()), 1e3 * float(period[slow].max())
    every = f"{lo:.0f} ms" if round(lo) == round(hi) else f"{lo:.0f}-{hi:.0f} ms"
    return [
        f"{few} of {status.size} rows TOO_FEW_RANGES: {int(slow.sum())} of {len(ids)} links range every "
        f"{every}, longer than the window's max age {max_age * 1e3:.0f} ms, so most windows miss them; "
        "--max-age S takes them in (a range up to S old, stale by S at the tag's speed), and --track "
        "ekf|smoother takes every range at its own time"
    ]


def _track(
    g: RangeGroup,
    rows: npt.NDArray[np.bool_],
    col: IntArray,
    block_anchors: FloatArray,
    tags: IntArray,
    opts: SolveOptions,
    sigma: float,
    asynchronous: bool,
    notes: list[str],
) -> Estimates:
    from uwbswarm.tracking import DEFAULT_Q
    from uwbswarm.tracking.batch import track_stream
    from uwbswarm.tracking.stream import StreamOptions
    from uwbswarm.tracking.windowed import START_MAX_RESIDUAL_SCALE

    k, mc = len(tags), len(block_anchors)
    if g.t is None:
        notes.append("epochs are not times: the trackers take epoch n at n seconds (give a 't' column)")
        t_range = g.key_values[rows]
        inter_t = g.inter_key
    else:
        t_range = g.t[rows]
        inter_t = g.inter_t if g.inter_t is not None else g.inter_key
    links = g.tag[rows] * mc + col[rows]
    if asynchronous:
        period, max_age = rate_and_age(t_range, links, opts, notes)
        out_t = output_times(t_range, period, opts)
        keys = out_t
    else:
        keys = np.unique(g.key_values)
        snap_t = keys if g.t is None else _snapshot_times(g, keys)
        period = float(np.median(np.diff(snap_t))) if len(snap_t) > 1 else 1.0
        max_age = opts.max_age if opts.max_age is not None else MAX_AGE_PERIODS * max(period, 1e-3)
        out_t = snap_t if opts.at is None else np.sort(opts.at)
        keys = keys if opts.at is None else out_t
    from uwbswarm.tracking.stream import RangeStream

    stream = RangeStream(
        t_range,
        g.tag[rows],
        col[rows],
        g.r[rows],
        height=None if g.height is None else g.height[rows],
        inter_t=inter_t if len(g.inter_r) else None,
        inter_a=g.inter_a if len(g.inter_r) else None,
        inter_b=g.inter_b if len(g.inter_r) else None,
        inter_range_m=g.inter_r if len(g.inter_r) else None,
    )
    sopts = StreamOptions(
        sigma=sigma,
        q=opts.q,  # None: each tag's from its innovations
        max_gap=opts.max_gap,
        max_age=max_age,
        height=opts.height,
        side=opts.side,
        smooth=opts.track is TrackMode.SMOOTHER,
        inter_sigma=_inter_sigma(opts, sigma) if len(g.inter_r) else None,
    )
    x0, x0_time, x0_sigma = _start_positions(opts, tags)

    # The process noise of each run, the latest last. With the delay calibration the first run is at the
    # default q: its track says where tags rest at their stated starts, and a stiffer motion model turns a
    # start stated a little off into a slow drift away from it. The q is then chosen on the corrected ranges.
    used_q: list[FloatArray] = []
    scored: list[IntArray] = []
    known = calibrates(opts) and bool(len(g.pair_r) or x0 is not None)  # ranges of known geometry
    first_q = DEFAULT_Q if opts.q is None and known else None

    def run(s: RangeStream, q_tags: float | None = None) -> Estimates:
        res = track_stream(
            block_anchors,
            s,
            out_t,
            k,
            sopts,
            tag_ids=tags,
            key=g.key if opts.at is None else "t",
            x0=x0,
            x0_time=x0_time,
            x0_sigma=x0_sigma,
            q_tags=q_tags,
        )
        used_q.append(res.q)
        scored.append(res.q_scored)
        return res.smoothed if res.smoothed is not None else res.filtered

    est = run(stream, first_q)
    stated_x0 = x0  # places the user states: the delay calibration's known geometry (joint fixes are not)
    if len(g.inter_r) and asynchronous and x0 is None:
        started = _cluster_starts(g, rows, col, block_anchors, tags, opts, sigma, out_t, max_age, est)
        if started is not None:
            x0, x0_time, x0_sigma, said = started
            notes.append(said)
            used_q.clear()
            scored.clear()
            est = run(stream, first_q)
    if known:
        est = calibrate_delays(g, block_anchors, stream, est, run, stated_x0, sigma, notes)
    if first_q is not None and len(used_q) == 1:
        est = run(stream)  # nothing calibrated: the q from the innovations of the ranges as they are
    if opts.q is None and k:
        said = ", ".join(
            f"tag {int(t)} {v:.2g}" + ("" if n else " (the default: no range of it scored)")
            for t, v, n in zip(tags, used_q[-1], scored[-1], strict=True)
        )
        notes.append(f"tracker process noise q from the innovations (m²/s³): {said} (--q sets it)")
    elif k:
        notes.append(f"tracker process noise q {opts.q:g} m²/s³ for every tag (stated)")
    if not np.array_equal(keys, est.times):
        est = dataclasses.replace(est, times=keys)
    placed = np.isfinite(est.positions).all(axis=-1).any(axis=0)
    refused = ~placed & (est.status == Status.INCONSISTENT).any(axis=0)
    if refused.any():
        notes.append(
            f"tags {tags[refused].tolist()}: no track started: the ranges of every fix that could start one "
            f"disagree beyond {START_MAX_RESIDUAL_SCALE:g} noise sigmas (RMS) at the scale {sigma:.3g} m "
            "(an anchor surveyed off, or links reading long: calibrate, or state --sigma); their rows are "
            "INCONSISTENT"
        )
    return est


#: Output times the first joint solve for track starts covers (:func:`_cluster_starts`); then 4x as many.
_CLUSTER_START_EPOCHS = 64


def _cluster_starts(
    g: RangeGroup,
    rows: npt.NDArray[np.bool_],
    col: IntArray,
    block_anchors: FloatArray,
    tags: IntArray,
    opts: SolveOptions,
    sigma: float,
    out_t: FloatArray,
    max_age: float,
    est: Estimates,
) -> tuple[FloatArray, FloatArray, FloatArray, str] | None:
    """Starts (positions (K, 3), times (K,), sigmas (K,), the note) for the tags a track never placed,
    from their first OK joint fix (anchor and tag-tag ranges together), or None when none has one.

    A tracker starts a tag from a fix of its own anchor ranges, or from them and the tags already tracked
    (:meth:`uwbswarm.tracking.windowed.WindowedFixes.cooperative_fix`); a cluster whose every tag sees too
    few anchors (3 in 3-D) never starts, though the joint solve places it. The joint solve runs over the
    first output times, then four times as many, until each such tag has its start (an OK fix with a finite
    covariance, whose residual test it passed). A start's sigma is its covariance's largest axis, widened by
    the motion inside the window as a tracker's own start fix is. These are starts, not known places: the
    delay calibration never takes them for its known geometry (their ranges hold the biases it measures)."""
    unplaced = ~np.isfinite(est.positions).all(axis=-1).any(axis=0)
    if not unplaced.any():
        return None
    k = len(tags)
    x0, t0, s0 = np.full((k, 3), np.nan), np.full(k, -np.inf), np.ones(k)
    n = min(_CLUSTER_START_EPOCHS, len(out_t))
    while True:
        sol = _joint_window(g, rows, col, block_anchors, k, opts, sigma, out_t[:n], max_age)
        ok = (
            (sol.status == Status.OK)
            & np.isfinite(sol.positions).all(axis=-1)
            & np.isfinite(sol.covariance).all(axis=(-1, -2))
        )
        if ok[:, unplaced].any(axis=0).all() or n == len(out_t):
            break
        n = min(4 * n, len(out_t))
    found = [kk for kk in np.flatnonzero(unplaced).tolist() if ok[:, kk].any()]
    if not found:
        return None
    from uwbswarm.tracking.windowed import START_VELOCITY_SIGMA

    motion = (START_VELOCITY_SIGMA * max_age) ** 2
    for kk in found:
        first = int(np.flatnonzero(ok[:, kk])[0])
        x0[kk], t0[kk] = sol.positions[first, kk], out_t[first]
        # Widened by the motion inside the window, as a tracker's own start fix is (tracking.windowed).
        s0[kk] = float(np.sqrt(np.linalg.eigvalsh(sol.covariance[first, kk])[-1] + motion))
    note = (
        f"tags {tags[found].tolist()}: tracks started from joint fixes of their anchor and tag-tag ranges "
        "(their own anchor ranges start none)"
    )
    return x0, t0, s0, note


def _start_positions(
    opts: SolveOptions, tags: IntArray
) -> tuple[FloatArray | None, FloatArray | None, FloatArray | float]:
    if opts.x0 is None or opts.x0_tags is None:
        return None, None, 1.0
    k = len(tags)
    x0 = np.full((k, 3), np.nan)
    t0 = np.full(k, -np.inf)
    s0 = np.ones(k)
    for row, tag in enumerate(opts.x0_tags.tolist()):
        i = int(np.searchsorted(tags, tag))
        if i < k and tags[i] == tag:
            x0[i] = opts.x0[row]
            if opts.x0_time is not None:
                t0[i] = opts.x0_time[row]
            if opts.x0_sigma is not None:
                s0[i] = opts.x0_sigma[row]
    return x0, t0, s0
