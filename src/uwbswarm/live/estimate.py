"""One frame's ranges to each UAV's fix: a batched robust (or a joint cluster) solve, then each UAV's EKF.

For a frame with ranges of K tags to M anchors:

1. **solve** in one batched call of :func:`uwbswarm.solvers.solve` (``method``, default ``auto``:
   Gauss-Newton with chi-square fault detection and exclusion) the tags that need a per-epoch fix: every
   tag without tracking (``--track none``, the fix is the output); with tracking, the tags that have no
   live track yet (the fix starts the track), or every tag with ``screen`` (tracked tags start their
   iteration at the track's prediction and the filter gets only the ranges the solver kept).
2. **cooperative solve** (opt-in, ``coop=True`` / ``live --coop``): the estimator keeps each tag's latest
   anchor ranges and the latest inter-UAV range of each pair (NODE frames' TAG blocks), each with its time.
   A tag of step 1 that has an inter-UAV range, heard within ``coop_window_s`` of the frame, to another tag
   heard within the window is solved instead by :func:`uwbswarm.coop.solve_cluster` (Huber loss) together
   with every tag connected to it that way (its cluster); its fix replaces the per-tag one and starts or
   feeds its track exactly as that would have. The start is the tracks' prediction, else the previous
   joint solution of the tag (within ``max_gap_s``), else :func:`uwbswarm.coop.initial_positions`. A tag
   that hears fewer than 4 anchors thus gets a fix through its neighbours (the per-tag solver gives
   ``too-few-ranges``). Tags with no fresh link keep the per-tag robust solve (a cluster of one is the
   same problem, and the per-tag solver adds fault exclusion and the coplanar-anchor check). The default
   window, 0.1 s, is five frame periods at 50 Hz: each tag's NODE frame comes at its own instant, so the
   cluster is made of ranges at most a few frames old (a UAV at 2 m/s moves 0.2 m in 0.1 s), short enough
   to be near-simultaneous and long enough that every tag of a 50 Hz network has reported once.
   Statuses of joint fixes: OK, NOT_CONVERGED, UNOBSERVABLE (its cluster reaches fewer than 3 distinct
   anchors).
3. **track** (``--track ekf``): the frame's ranges (and the inter-UAV ranges of NODE frames) go to the
   per-range tracker of :class:`uwbswarm.tracking.stream.StreamTracker`, the one ``uwbswarm solve --track
   ekf`` runs: each tag's filter is predicted to the frame time and updated range by range, each range gated
   by its normalised innovation; a tag without a track starts from the windowed fix of its latest ranges
   (or, with ``coop``, from its joint fix); every known tag is reported at every frame (so that a replay and
   ``solve --track ekf --at <frame times>`` on the decoded capture give the same fixes) and the frame's tags
   are published with the tracker's status (:class:`uwbswarm.estimate.Status`).

With tracking, no per-frame solve is needed (the tracker's gate does the per-range screening); ``screen``
adds the robust solve of every tag to each frame and withholds the ranges it excludes (see
``benchmarks/bench_live_latency.py --screen``).

**Noise scale.** Unless sigma is stated (``live --sigma``), the range noise scale every solve, gate and
covariance uses is measured as the run goes (:class:`uwbswarm.estimate.OnlineNoiseScale`: the per-link
robust statistic of ``solve`` over each link's latest residuals): from the per-epoch fixes, or with tracking
from a plain Gauss-Newton fix of each tag at most every ``_NOISE_PROBE_S``. **Common bias.** Unless stated
(``live --tag-bias``) or calibrated, the bias common to each tag's links is measured the same way
(:class:`uwbswarm.ranging.common_bias.OnlineCommonBias`, from those plain fixes of every tag) and taken off
its ranges once the anchors determine it; where they do not (anchors in one plane never do), what its prior
keeps, as ``solve`` does. **Process noise.** Unless stated (``live --q``), each tag's q is chosen as
``solve`` chooses it, over the tag's ranges of the last 20 s, again every 10 s
(:class:`uwbswarm.tracking.batch.OnlineProcessNoise`: one tag per choice, so a run of 30 tags pays a few ms
three times a second); until then the default 1 m²/s³. **Mirror.** With every anchor in
one horizontal plane, fixes and tracks take the tags above it unless ``side`` says otherwise (as ``solve``).

The frame time is the device's ``local_time`` when the frame has one (its clock is the ranging clock), else
the arrival time of the frame's last byte; the cooperative window is measured on the same clock (the one
the filters use).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import BoolArray, FloatArray, IntArray
from uwbswarm.errors import ConfigError
from uwbswarm.estimate import (
    CHI2_95,
    MAX_VALLEY_ARC_RAD,
    OnlineNoiseScale,
    Status,
    bias_covariance,
    inter_range_sigma,
    layout_extent,
    seen_unknowns,
    status_names,
    valley_bend,
)
from uwbswarm.live.cluster import CoopMemory
from uwbswarm.live.config import DEFAULT_COOP_WINDOW_S, EstimatorConfig, TrackMode
from uwbswarm.live.records import TagFix
from uwbswarm.ranging.common_bias import OnlineCommonBias
from uwbswarm.solvers import FixResult, solve
from uwbswarm.solvers.minima import SidePrior, settle
from uwbswarm.solvers.mirror import (
    Side,
    default_side,
    mirror_plane,
    near_mirror,
    resolve_side,
    track_mirror,
)
from uwbswarm.tracking.batch import OnlineProcessNoise
from uwbswarm.tracking.models import DEFAULT_Q
from uwbswarm.tracking.stream import RangeStream, StreamOptions, StreamTracker

__all__ = ["DEFAULT_COOP_WINDOW_S", "Estimator", "EstimatorConfig", "TrackMode", "warm_up"]


# Weight of the newest interval in the per-tag rate estimate (exponential moving average).
_RATE_SMOOTHING = 0.1
# Step tolerance of the live solve, m: far below UWB noise; the default 1e-7 m costs iterations for nothing.
_LIVE_TOL_M = 1e-4
# Iteration cap of the live joint solve: warm-started clusters converge in a few iterations.
_COOP_MAX_ITER = 20
# An anchor range whose final Huber weight is below this counts as excluded (|u| > 2.7 sigma for c = 1.345).
_COOP_KEEP_WEIGHT = 0.5
# With tracking, a tag's frame is also solved on its own for the noise scale at most this often, s: 5 fixes
# per second and tag measure the scale within a few seconds (MIN_RESIDUALS ranges) and cost, at 0.3-0.6 ms
# per fix, a tenth of the frames of a 50 Hz tag rather than all of them.
_NOISE_PROBE_S = 0.2
# Segments over which the links' levels are taken for the floor (uwbswarm.estimate.link_spread), s: within
# the 0.25-2 s over which the level scatter of an anchor surveyed off its place reads the same, and long
# enough for 10 of the probes' residuals per link.
_LINK_SEGMENT_S = 2.0


class Estimator:
    """Per-frame fixes for a fixed anchor set.

    Parameters
    ----------
    anchors : (M, 3) float64, m
        In the order the range columns use (LinkTrack A0, A1, ...).
    config : EstimatorConfig
    """

    def __init__(
        self, anchors: npt.ArrayLike, config: EstimatorConfig, *, anchor_covariance: FloatArray | None = None
    ) -> None:
        self.anchors = np.asarray(anchors, dtype=np.float64)
        #: How well the anchors are known ((M, 3, 3) m², a calibration's sigma columns), in every covariance.
        self.anchor_covariance = anchor_covariance
        if self.anchors.ndim != 2 or self.anchors.shape[1] != 3 or len(self.anchors) == 0:
            raise ConfigError(f"anchors have shape {self.anchors.shape}; expected (M, 3) with M >= 1")
        self.config = config
        #: The side of the anchors' plane that resolves coplanar anchors' mirror (None: no prior), and
        #: whether it is the default of one horizontal plane rather than the configured one.
        self.side: Side | None = Side.parse(config.side) if config.side else default_side(self.anchors)
        self._mirror_plane = mirror_plane(self.anchors)  # fixed anchors: once, not per frame
        self._extent = layout_extent(self.anchors)
        self._side_prior_at: tuple[float, SidePrior | None] | None = None  # (spread, prior): _side_prior
        self.side_is_default = config.side is None and self.side is not None
        self._last_t: dict[int, float] = {}
        self._rate: dict[int, float] = {}
        track_opts = StreamOptions(
            sigma=config.sigma_m,
            q=DEFAULT_Q if config.accel_psd is None else config.accel_psd,
            max_gap=config.max_gap_s,
            max_age=config.max_age_s,
            side=None if self.side is None else self.side.value,
            # A tag-tag range's own deviation (at the prior scale here; each chunk's at the scale measured).
            inter_sigma=self._inter_sigma(config.sigma_m),
        )
        tracking = config.track is TrackMode.EKF
        self._tracks = StreamTracker(self.anchors, track_opts) if tracking else None
        #: Each tag's process noise learned as the run goes (None: stated, or no tracking).
        self.q_learner = (
            OnlineProcessNoise(self.anchors, track_opts) if tracking and config.accel_psd is None else None
        )
        self._slot: dict[int, int] = {}
        self._noise = OnlineNoiseScale(config.sigma_m) if config.estimate_sigma else None
        #: The bias common to each tag's links, measured as the run goes (None: stated, or calibrated
        #: radios), from plain fixes of each tag's anchor ranges alone (as offline: a cluster's tag-tag
        #: ranges hold its biases). Before its first fit: the prior's mean over anchors in one plane, which
        #: never determine it, and 0 over anchors that may (they will within seconds; a guess would move
        #: every fix till then). The mean of two tags' biases comes off their tag-tag range (radios alike).
        self.common_bias: OnlineCommonBias | None = None
        link, common = config.bias_sigma
        if config.tag_bias is None and common > 0:
            flat = track_mirror(self.anchors, config.sigma_m, None) is not None
            self.common_bias = OnlineCommonBias(
                self.anchors,
                prior_mean=config.common_bias_mean,
                prior_sigma=common,
                link_sigma=link,
                start=None if flat else 0.0,
            )
        # Noise-scale probes, with tracking: the tracker solves no tag itself.
        self._noise_probes = self._noise is not None and self._tracks is not None and not config.screen
        self._probed: dict[int, float] = {}
        self._coop = CoopMemory(len(self.anchors), config.coop_window_s) if config.coop else None
        # Load (on a fresh install: compile, ~15 s once) the solvers' compiled loops before the first frame.
        probe = self.anchors.mean(axis=0) + np.array([0.31, 0.17, 0.07])
        solve(
            self.anchors,
            np.linalg.norm(probe - self.anchors, axis=1)[None],
            method=config.method,
            sigma=config.sigma_m,
            tol=_LIVE_TOL_M,
        )

    def _inter_sigma(self, sigma: float) -> float:
        """The deviation the tracker gives a tag-tag range at range noise ``sigma`` (solve's rule,
        :func:`uwbswarm.estimate.inter_range_sigma`, at the configured bias deviations)."""
        return inter_range_sigma(sigma, *self.config.bias_sigma)

    def anchor_misfits(self, anchor_ids: IntArray) -> list[str]:
        """The note naming anchors (by ``anchor_ids``, in column order) whose residuals scatter far beyond
        the others', as ``solve`` names them (:func:`uwbswarm.pipeline.honest.anchor_misfits`), from the
        residuals the noise scale holds now; none while the scale is not measured."""
        if self._noise is None:
            return []
        from uwbswarm.pipeline.honest import anchor_misfits

        links, resid = self._noise.residuals()
        m = len(self.anchors)
        return anchor_misfits(resid, links % m, links, np.asarray(anchor_ids))

    @property
    def link_sigma(self) -> float:
        """The per-link bias deviation of the floor, m: the configured one, or the links' level scatter
        measured from the residuals so far (:meth:`OnlineNoiseScale.link_spread`) where that is larger, as
        ``solve`` raises it (``pipeline.honest._measured_link_prior``). Over
        :data:`_LINK_SEGMENT_S` segments: the probes' 5 fixes per second give 10 residuals per segment."""
        link = self.config.bias_sigma[0]
        if self._noise is None or not self.config.estimate_link_sigma:
            return link
        found = self._noise.link_spread(len(self.anchors), _LINK_SEGMENT_S)
        return link if found is None or found <= link else found

    @property
    def link_sigma_measured(self) -> bool:
        """True once :attr:`link_sigma` is the measured scatter, not the configured deviation."""
        return self.link_sigma > self.config.bias_sigma[0]

    def link_sigma_note(self) -> str:
        """What the summary says of a measured :attr:`link_sigma` (``solve``'s note, live's segments)."""
        found = self.link_sigma
        return (
            f"the links' levels (over each {_LINK_SEGMENT_S:g} s) scatter {found:.3f} m about their tags' "
            "(from the fixes' residuals: link biases, or an anchor off its surveyed place), more than the "
            f"prior {self.config.bias_sigma[0]:g} m per link: the bias floor takes {found:.3f} m "
            "(--bias-sigma sets it)"
        )

    @property
    def sigma_m(self) -> float:
        """The range noise scale in use, m: measured from the residuals so far, or the configured one."""
        return self.config.sigma_m if self._noise is None else self._noise.sigma

    def learned_q(self) -> dict[int, float]:
        """Each tag's process noise learned so far, m²/s³, by tag id (tags without one left out)."""
        if self.q_learner is None:
            return {}
        q = self.q_learner.q
        return {
            tag: float(q[slot]) for tag, slot in self._slot.items() if slot < len(q) and np.isfinite(q[slot])
        }

    @property
    def sigma_measured(self) -> bool:
        """True once the scale in use comes from the run's residuals."""
        return self._noise is not None and self._noise.measured

    def _learn(
        self, tag_ids: IntArray, ranges: FloatArray, positions: FloatArray, covariance: FloatArray, t: float
    ) -> None:
        """Feed the noise scale with the residuals of per-tag fixes: every range of the frame, kept or
        excluded by the solver, minus the distance from the fix to its anchor, times ``sqrt(n / (n - p))``.

        A fix of n ranges and p unknowns leaves ``(n - p) / n`` of the ranges' variance in its residuals
        (:func:`uwbswarm.estimate.noise_scale`); p is 3, or 2 where the fix's covariance is not finite (a fix
        in the plane of anchors at one height sees no height: ``pipeline.quality.fit_redundancy``); fixes
        without redundancy say nothing of the noise. The
        excluded ranges count too, as offline (:func:`uwbswarm.pipeline.quality.range_residuals`): residuals
        of the kept ranges alone would depend on the exclusions, so on the scale in use, and a scale that
        starts low would hold itself down.
        """
        assert self._noise is not None  # called only when the scale is measured
        m = len(self.anchors)
        resid = ranges - np.linalg.norm(positions[:, None, :] - self.anchors, axis=2)
        n = np.isfinite(resid).sum(axis=1).astype(np.float64)
        p = seen_unknowns(positions, covariance, 3)
        ok = n > p
        if not ok.any():
            return
        scaled = resid[ok] * np.sqrt(n[ok] / (n[ok] - p[ok]))[:, None]
        links = tag_ids[ok][:, None] * m + np.arange(m)
        self._noise.add(links.ravel(), scaled.ravel(), t)

    def _probe(self, tag_ids: IntArray, ranges: FloatArray, t: float, solved: BoolArray) -> None:
        """Solve each tag at most every :data:`_NOISE_PROBE_S`, with plain Gauss-Newton, for the noise scale
        (with tracking: the tags not solved this frame) and the common bias (every tag: its fixes use every
        range, as offline, since a fault-excluding solve takes a large common bias for NLOS)."""
        want = ~solved if self._noise_probes else np.zeros(len(tag_ids), dtype=bool)
        due = np.array([t - self._probed.get(tag, -np.inf) >= _NOISE_PROBE_S for tag in tag_ids.tolist()])
        due &= np.isfinite(ranges).sum(axis=1) > 3
        if self.common_bias is None:
            due &= want
        if not due.any():
            return
        for tag in tag_ids[due].tolist():
            self._probed[tag] = t
        # Plain Gauss-Newton: with equal weights its fix does not depend on the scale in use, so neither do
        # its residuals (a fault-excluding fit at a wrong scale would drop ranges that are merely noisy).
        fix = solve(self.anchors, ranges[due], method="gn", sigma=self.sigma_m, tol=_LIVE_TOL_M)
        rows = want[due]
        if rows.any():
            self._learn(tag_ids[due][rows], ranges[due][rows], fix.positions[rows], fix.covariance[rows], t)
        if self.common_bias is not None:
            # Only fixes the geometry determines speak (pipeline.quality.tag_biases).
            arc = valley_bend(fix.positions, fix.covariance, self.anchors)[1]
            good = (fix.status == Status.OK) & (arc <= MAX_VALLEY_ARC_RAD)
            self.common_bias.add(tag_ids[due][good], fix.positions[good], ranges[due][good], self.sigma_m)

    def _rates(self, tag_ids: IntArray, t: float) -> list[float]:
        rates = []
        for tag in tag_ids.tolist():
            last = self._last_t.get(tag)
            rate = self._rate.get(tag, 0.0)
            if last is not None and t > last:
                inst = 1.0 / (t - last)
                rate = inst if rate == 0.0 else (1 - _RATE_SMOOTHING) * rate + _RATE_SMOOTHING * inst
            self._last_t[tag] = t
            self._rate[tag] = rate
            rates.append(rate)
        return rates

    def _slots(self, tag_ids: npt.ArrayLike) -> IntArray:
        """The tracker's index of each tag id (new tags get the next one)."""
        out = []
        for tag in np.asarray(tag_ids, dtype=np.int64).tolist():
            slot = self._slot.get(tag)
            if slot is None:
                slot = self._slot[tag] = len(self._slot)
            out.append(slot)
        return np.array(out, dtype=np.int64)

    def _predicted(self, tag_ids: IntArray, t: float) -> FloatArray | None:
        """(K, 3) live tracks' positions predicted to ``t`` (NaN without one); None if no tag has one."""
        if self._tracks is None:
            return None
        tr = self._tracks
        slots = self._slots(tag_ids)
        tr.ensure_tags(len(self._slot))
        live = tr.live[slots]
        if not live.any():
            return None
        dt = (t - tr.t_state[slots])[:, None]
        pos = tr.x[slots, :3] + dt * tr.x[slots, 3:]
        return np.where(live[:, None], pos, np.nan)

    def _solve(self, tag_ids: IntArray, ranges: FloatArray, t: float) -> tuple[_Fixes, BoolArray]:
        """Per-epoch fixes of the tags that need one; returns them and which tags were solved (K,) bool.

        Without tracking, or with ``screen``, every tag is solved, tracked tags starting from their
        prediction. With tracking and ``coop``, tags without a track are solved jointly (their fix starts the
        track). Otherwise none is: the tracker starts its tracks itself.
        """
        cfg = self.config
        k = len(tag_ids)
        x0 = self._predicted(tag_ids, t)
        has_track: BoolArray = np.zeros(k, dtype=bool)
        if x0 is not None:
            has_track = np.asarray(np.isfinite(x0).all(axis=1), dtype=bool)
        if self._tracks is None or cfg.screen:
            solved: BoolArray = np.ones(k, dtype=bool)
        elif self._coop is not None:
            solved = ~has_track
        else:
            solved = np.zeros(k, dtype=bool)
        out = _Fixes.empty(k, len(self.anchors))
        joint: BoolArray = np.zeros(k, dtype=bool)
        if self._coop is not None and solved.any():
            joint = self._solve_joint(tag_ids, solved, t, out)
        if self._tracks is not None and not cfg.screen:
            return out, joint
        for group in (solved & ~has_track & ~joint, solved & has_track & ~joint):
            if not group.any():
                continue
            start = None if x0 is None or not has_track[group].all() else x0[group]
            fix = solve(
                self.anchors, ranges[group], method=cfg.method, sigma=self.sigma_m, x0=start, tol=_LIVE_TOL_M
            )
            placed = None
            if self.side is not None:
                placed = fix.status == Status.AMBIGUOUS  # as solve: placed by the side prior
                pos, status = resolve_side(self.anchors, fix.positions, fix.status, fix.used, self.side)
                fix = replace(fix, positions=pos, status=status)
            if self._tracks is None:  # the fixes are the output: as solve settles them
                prior = self._side_prior(float(np.hypot(self.sigma_m, self.link_sigma)))
                fix = settle(self.anchors, ranges[group], fix, self.sigma_m, prior=prior, skip=placed).fix
            out.fill(group, fix)
            if self._noise is not None:
                self._learn(tag_ids[group], ranges[group], fix.positions, fix.covariance, t)
        return out, solved | joint

    def _side_prior(self, spread: float) -> SidePrior | None:
        """:meth:`SidePrior.of_layout` of the anchors at range deviation ``spread``, m (kept while the
        deviation stays: the anchors are fixed)."""
        if self._side_prior_at is None or self._side_prior_at[0] != spread:
            self._side_prior_at = (spread, SidePrior.of_layout(self.anchors, spread, self.side))
        return self._side_prior_at[1]

    def _solve_joint(self, tag_ids: IntArray, solved: BoolArray, t: float, out: _Fixes) -> BoolArray:
        """Joint fixes of the solved tags that have fresh inter-UAV links; returns which rows it filled."""
        # Imported here: uwbswarm.coop pulls in gtsam, which the default path does not need at start-up.
        from uwbswarm.coop import Loss, initial_positions, solve_cluster

        assert self._coop is not None  # called only with coop
        cfg = self.config
        rows = {tag: i for i, tag in enumerate(tag_ids.tolist()) if solved[i]}
        cluster, ranges, inter = self._coop.cluster(list(rows), t)
        joint: BoolArray = np.zeros(len(tag_ids), dtype=bool)
        if not cluster:
            return joint
        ids = np.array(cluster, dtype=np.int64)
        x0 = np.full((len(cluster), 3), np.nan)
        predicted = self._predicted(ids, t)
        if predicted is not None:
            x0 = predicted
        for i, tag in enumerate(cluster):
            if not np.isfinite(x0[i]).all():
                x0[i] = self._coop.previous(tag, t, cfg.max_gap_s)
        missing = ~np.isfinite(x0).all(axis=1)
        if missing.any():
            x0[missing] = initial_positions(self.anchors, ranges, inter, sigma=self.sigma_m)[missing]
        fix = solve_cluster(
            self.anchors,
            ranges,
            inter,
            x0=x0,
            sigma=self.sigma_m,
            loss=Loss.HUBER,
            max_iter=_COOP_MAX_ITER,
            tol=_LIVE_TOL_M,
        )
        self._coop.remember_solution(cluster, fix.positions, t)
        for c, tag in enumerate(cluster):
            row = rows.get(tag)
            if row is None:
                continue
            joint[row] = True
            used = np.isfinite(ranges[c]) & (np.nan_to_num(fix.weights_anchor[c]) >= _COOP_KEEP_WEIGHT)
            out.positions[row] = fix.positions[c]
            out.covariance[row] = fix.covariance[c]
            out.used[row] = used
            out.n_used[row] = int(used.sum()) + int(fix.n_inter[c])
            out.status[row] = int(fix.status[c])  # the one status vocabulary
        return joint

    def estimate(
        self,
        tag_ids: IntArray,
        ranges: FloatArray,
        t_arrival: float,
        t_device: float | None = None,
        anchor_ids: IntArray | None = None,
        peers: tuple[tuple[int, int, float], ...] = (),
    ) -> tuple[tuple[TagFix, ...], float, float]:
        """Fixes of the K tags of one frame.

        Parameters
        ----------
        tag_ids : (K,) int
        ranges : (K, M) float64, m, NaN where missing
        t_arrival : float, s
            Arrival of the frame's last byte (run clock).
        t_device : float, s, optional
            The frame's own clock.
        anchor_ids : (M,) int, optional
            Ids used as keys of the ``ranges`` dict of each fix (default 0..M-1).
        peers : tuple of (tag id, other tag id, range m)
            Inter-UAV ranges of the frame (used by the filters, and with ``coop`` by the joint solve).

        Returns
        -------
        fixes : tuple of TagFix, in the frame's tag order (status: a :class:`Status` name)
        solve_s, track_s : float, s
            Time spent in the solver and in the filters.
        """
        if ranges.shape != (len(tag_ids), len(self.anchors)):
            raise ConfigError(
                f"ranges have shape {ranges.shape}; expected ({len(tag_ids)}, {len(self.anchors)})"
            )
        if len(tag_ids) == 0:
            return (), 0.0, 0.0
        t = t_device if t_device is not None else t_arrival
        keys = list(range(len(self.anchors))) if anchor_ids is None else [int(i) for i in anchor_ids]
        if self.common_bias is not None:
            # The common bias measured so far (a stated one is the caller's): a range no longer than it is
            # no range; a tag-tag range loses the mean of its two tags' (radios alike).
            ranges = ranges - self.common_bias.bias(tag_ids)[:, None]
            ranges = np.where(ranges > 0.0, ranges, np.nan)
            if peers:
                ends = self.common_bias.bias([v for a, b, _ in peers for v in (a, b)]).reshape(-1, 2)
                peers = tuple(
                    (a, b, z - 0.5 * float(e.sum())) for (a, b, z), e in zip(peers, ends, strict=True)
                )
        start = time.perf_counter()
        if self._coop is not None:
            self._coop.remember(tag_ids, ranges, peers, t)
        fix, solved = self._solve(tag_ids, ranges, t)
        if self.common_bias is not None or self._noise_probes:
            self._probe(tag_ids, ranges, t, solved)
        done_solve = time.perf_counter()
        rates = self._rates(tag_ids, t)
        velocities: FloatArray | None = None
        if self._tracks is not None:
            positions, covariances, velocities, n_used, codes = self._track(
                tag_ids, ranges, t, fix, solved, peers
            )
            source = "track"
        else:
            positions, covariances, n_used, codes = fix.positions, fix.covariance, fix.n_used, fix.status
            source = "solver"
        if self._coop is None:
            # The side prior for mirrors of nearly coplanar anchors, as the offline pipeline applies it
            # (pipeline.quality.finish_quality: before the bias floor, from the estimator's own covariance).
            near = near_mirror(
                self.anchors,
                positions,
                covariances,
                self.sigma_m,
                self.side,
                velocities,
                bias_sigma=self.link_sigma,
                plane=self._mirror_plane,
            )
            positions, covariances, velocities = near.positions, near.covariance, near.velocities
            codes = np.where(near.ambiguous & (codes == Status.OK), int(Status.AMBIGUOUS), codes)
        if any(v > 0 for v in self.config.bias_sigma) or self.anchor_covariance is not None:
            # The covariance of the ranges' steady biases, which no filtering shrinks (the common bias's
            # own deviation where it is measured), and of the anchors' positions where they are known to be
            # uncertain.
            common = self.config.bias_sigma[1]
            spread = common if self.common_bias is None else self.common_bias.sigma(tag_ids)
            covariances = covariances + bias_covariance(
                positions, self.anchors, self.link_sigma, spread, anchor_covariance=self.anchor_covariance
            )
        if self._coop is None:
            # The bend of weak directions (pipeline.quality.with_valley_bend), and no 95 % region that
            # reaches farther than the tag's ranges allow (pipeline.quality._beyond_reach).
            extra, arc = valley_bend(positions, covariances, self.anchors)
            covariances = covariances + extra
            codes = np.where(
                (codes == Status.OK) & (arc > MAX_VALLEY_ARC_RAD), int(Status.ILL_CONDITIONED), codes
            )
            # Each tag's longest range in this frame, plus the layout's extent (offline: the run's ranges).
            heard = np.isfinite(ranges).any(axis=1)
            longest = np.max(np.where(np.isfinite(ranges), ranges, 0.0), axis=1)
            limit: FloatArray | float = np.where(heard, longest + self._extent, np.inf)
        else:
            # Joint fixes' valleys are their tag-tag ranges' too, so no bend is taken; but a 95 % region
            # wider than the whole anchor layout is no determined place (a track's first updates after a
            # start from a joint fix of a barely observed tag: sigmas of 1e5 m on TIERS case 4, said OK).
            limit = self._extent
        wide = np.sqrt(np.nan_to_num(np.linalg.eigvalsh(np.nan_to_num(covariances))[:, -1], nan=0.0))
        codes = np.where(
            (codes == Status.OK) & (np.sqrt(CHI2_95[3]) * wide > limit), int(Status.ILL_CONDITIONED), codes
        )
        status = status_names(codes).tolist()
        done_track = time.perf_counter()
        # Plain Python lists from here: per-tag numpy indexing would cost more than the filters.
        finite = np.isfinite(ranges).tolist()
        vel = [None] * len(tag_ids) if velocities is None else list(velocities)
        out = tuple(
            TagFix(
                tag_id=tag,
                position=pos,
                covariance=cov,
                velocity=v,
                n_used=used,
                ranges={key: r for key, r, ok in zip(keys, row, fin, strict=True) if ok},
                status=word,
                rate_hz=rate,
                source=source,
            )
            for tag, pos, cov, v, used, row, fin, word, rate in zip(
                tag_ids.tolist(),
                list(positions),
                list(covariances),
                vel,
                n_used.tolist(),
                ranges.tolist(),
                finite,
                status,
                rates,
                strict=True,
            )
        )
        return out, done_solve - start, done_track - done_solve

    def _track(
        self,
        tag_ids: IntArray,
        ranges: FloatArray,
        t: float,
        fix: _Fixes,
        solved: BoolArray,
        peers: tuple[tuple[int, int, float], ...],
    ) -> tuple[FloatArray, FloatArray, FloatArray, IntArray, IntArray]:
        """Feed the frame to the tracker and report its tags: positions, covariances, velocities, ranges
        used and status codes (K,...)."""
        tr = self._tracks
        assert tr is not None  # called only with tracking
        slots = self._slots(tag_ids)
        pairs = [(int(a), int(b), float(z)) for a, b, z in peers if int(a) != int(b) and z > 0.0]
        peer_slots = self._slots([v for a, b, _ in pairs for v in (a, b)])
        tr.ensure_tags(len(self._slot))
        joint = solved & np.isfinite(fix.positions).all(axis=1)
        for row in np.flatnonzero(joint & ~tr.live[slots]).tolist():  # a joint fix starts a track
            sigma = float(np.sqrt(max(np.trace(np.nan_to_num(fix.covariance[row])) / 3.0, 1e-6)))
            tr.set_prior(int(slots[row]), fix.positions[row], sigma, t)
        use = np.isfinite(ranges) & (ranges > 0)
        if self.config.screen:
            use &= np.where(solved[:, None], fix.used, True)  # withhold what the robust solver excluded
        rows, cols = np.nonzero(use)
        if self._noise is not None and pairs:
            # Tag-tag ranges at the noise scale measured so far, as the anchor ranges get it (the options
            # remade only when it moved: they are checked on every change).
            inter = self._inter_sigma(self.sigma_m)
            if inter != tr.opts.inter_sigma:
                tr.opts = replace(tr.opts, inter_sigma=inter)
        chunk = RangeStream(
            np.full(len(rows), t),
            slots[rows],
            cols.astype(np.int64),
            ranges[rows, cols],
            sigma=None if self._noise is None else np.full(len(rows), self.sigma_m),
            inter_t=np.full(len(pairs), t) if pairs else None,
            inter_a=peer_slots[0::2] if pairs else None,
            inter_b=peer_slots[1::2] if pairs else None,
            inter_range_m=np.array([z for _, _, z in pairs]) if pairs else None,
        )
        est, _nis, _acc = tr.process(chunk, [t])
        if self.q_learner is not None:
            learned = self.q_learner.add(chunk, t, tr.k, self.sigma_m)
            if learned is not None:
                tr.q_tags[: len(learned)] = np.where(np.isfinite(learned), learned, tr.q_tags[: len(learned)])
        return (
            est.positions[0, slots],
            est.covariance[0, slots],
            est.velocities[0, slots] if est.velocities is not None else np.full((len(slots), 3), np.nan),
            est.n_ranges[0, slots],
            est.status[0, slots],
        )


@dataclass(slots=True)
class _Fixes:
    """The parts of per-epoch fixes the estimator uses, for all K tags of a frame (NaN where not solved)."""

    positions: FloatArray
    covariance: FloatArray
    used: BoolArray
    n_used: IntArray
    status: IntArray

    @classmethod
    def empty(cls, k: int, m: int) -> _Fixes:
        return cls(
            np.full((k, 3), np.nan),
            np.full((k, 3, 3), np.nan),
            np.zeros((k, m), dtype=bool),
            np.zeros(k, dtype=np.int64),
            np.full(k, int(Status.OK), dtype=np.int64),
        )

    def fill(self, rows: BoolArray, fix: FixResult) -> None:
        self.positions[rows] = fix.positions
        self.covariance[rows] = fix.covariance
        self.used[rows] = fix.used
        self.n_used[rows] = fix.n_used
        self.status[rows] = fix.status


def warm_up(config: EstimatorConfig) -> None:
    """Run the estimator once on a made-up frame, before any real one comes: numba compiles (or loads from
    its cache) the solver and tracker loops on first use, and inside the real-time loop that first use held
    a live stream for 6.7 s (a first ``live`` after an install). Loaded from the cache it takes about
    0.75 s, before the port is opened, so no frame waits for it."""
    anchors = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 10.0, 0.0], [0.0, 10.0, 3.0]])
    est = Estimator(anchors, replace(config, side=None))
    where = np.array([4.0, 5.0, 1.5])
    ranges = np.linalg.norm(where - anchors, axis=1)[None]
    for i in range(3):  # a start, then updates
        est.estimate(np.array([1]), ranges, 0.05 * i)
