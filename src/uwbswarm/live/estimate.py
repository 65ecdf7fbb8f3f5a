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
   Status words of joint fixes: ``ok``, ``not-converged``, ``unobservable`` (its cluster reaches fewer
   than 3 distinct anchors).
3. **track** (``--track ekf``, :mod:`uwbswarm.tracking.bank`): each tag's filter is predicted to the frame
   time and updated range by range, each range gated by its normalised innovation; inter-UAV ranges of
   NODE frames update the reporting UAV against the other's track. The published fix is the filtered
   position and velocity with the filter's covariance; ``n_used`` counts the ranges the filter accepted and
   the status is ``ok`` (or ``coasting`` when every range was gated out). A tag silent for longer than
   ``max_gap_s`` starts a new track.

Solving only to start tracks keeps the cost of a 30-tag frame near a millisecond (the filter's gate does the
per-range screening); ``screen`` adds the robust solve of every tag to each frame (see
``benchmarks/bench_live_latency.py --screen``).

The frame time is the device's ``local_time`` when the frame has one (its clock is the ranging clock), else
the arrival time of the frame's last byte; the cooperative window is measured on the same clock (the one
the filters use).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from uwbswarm.errors import ConfigError
from uwbswarm.live.config import DEFAULT_COOP_WINDOW_S, EstimatorConfig, TrackMode
from uwbswarm.live.records import TagFix
from uwbswarm.solvers import FixResult, FixStatus, solve
from uwbswarm.tracking.bank import TrackBank

__all__ = ["DEFAULT_COOP_WINDOW_S", "Estimator", "EstimatorConfig", "TrackMode"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

# Weight of the newest interval in the per-tag rate estimate (exponential moving average).
_RATE_SMOOTHING = 0.1
# Step tolerance of the live solve, m: far below UWB noise; the default 1e-7 m costs iterations for nothing.
_LIVE_TOL_M = 1e-4
# Iteration cap of the live joint solve: warm-started clusters converge in a few iterations.
_COOP_MAX_ITER = 20
# An anchor range whose final Huber weight is below this counts as excluded (|u| > 2.7 sigma for c = 1.345).
_COOP_KEEP_WEIGHT = 0.5


#: FixStatus code -> the status word of a fix (``ok``, ``too-few-ranges``...).
_STATUS_WORDS = {int(s): s.name.lower().replace("_", "-") for s in FixStatus}
#: Code of a joint fix whose cluster reaches fewer than 3 anchors (past the FixStatus codes).
_UNOBSERVABLE = 100
_STATUS_WORDS[_UNOBSERVABLE] = "unobservable"


class Estimator:
    """Per-frame fixes for a fixed anchor set.

    Parameters
    ----------
    anchors : (M, 3) float64, m
        In the order the range columns use (LinkTrack A0, A1, ...).
    config : EstimatorConfig
    """

    def __init__(self, anchors: npt.ArrayLike, config: EstimatorConfig) -> None:
        self.anchors = np.asarray(anchors, dtype=np.float64)
        if self.anchors.ndim != 2 or self.anchors.shape[1] != 3 or len(self.anchors) == 0:
            raise ConfigError(f"anchors have shape {self.anchors.shape}; expected (M, 3) with M >= 1")
        self.config = config
        self._last_t: dict[int, float] = {}
        self._rate: dict[int, float] = {}
        self._tracks = (
            TrackBank(self.anchors, config.sigma_m, config.accel_psd, config.max_gap_s)
            if config.track is TrackMode.EKF
            else None
        )
        self._coop = _CoopMemory(len(self.anchors), config.coop_window_s) if config.coop else None
        # Load (on a fresh install: compile, ~15 s once) the solvers' compiled loops before the first frame.
        probe = self.anchors.mean(axis=0) + np.array([0.31, 0.17, 0.07])
        solve(
            self.anchors,
            np.linalg.norm(probe - self.anchors, axis=1)[None],
            method=config.method,
            sigma=config.sigma_m,
            tol=_LIVE_TOL_M,
        )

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

    def _solve(self, tag_ids: IntArray, ranges: FloatArray, t: float) -> tuple[_Fixes, BoolArray]:
        """Per-epoch fixes of the tags that need one; returns them and which tags were solved (K,) bool.

        Without tracking, or with ``screen``, every tag is solved, tracked tags starting from their
        prediction. Otherwise only tags without a live track are (their fix starts the track).
        """
        cfg = self.config
        k = len(tag_ids)
        x0 = None if self._tracks is None else self._tracks.predicted(tag_ids, t)
        has_track: BoolArray = np.zeros(k, dtype=bool)
        if x0 is not None:
            has_track = np.asarray(np.isfinite(x0).all(axis=1), dtype=bool)
        solved: BoolArray = np.ones(k, dtype=bool) if self._tracks is None or cfg.screen else ~has_track
        out = _Fixes.empty(k, len(self.anchors))
        joint: BoolArray = np.zeros(k, dtype=bool)
        if self._coop is not None and solved.any():
            joint = self._solve_joint(tag_ids, solved, t, out)
        for group in (solved & ~has_track & ~joint, solved & has_track & ~joint):
            if not group.any():
                continue
            start = None if x0 is None or not has_track[group].all() else x0[group]
            fix = solve(
                self.anchors, ranges[group], method=cfg.method, sigma=cfg.sigma_m, x0=start, tol=_LIVE_TOL_M
            )
            out.fill(group, fix)
        return out, solved

    def _solve_joint(self, tag_ids: IntArray, solved: BoolArray, t: float, out: _Fixes) -> BoolArray:
        """Joint fixes of the solved tags that have fresh inter-UAV links; returns which rows it filled."""
        # Imported here: uwbswarm.coop pulls in gtsam, which the default path does not need at start-up.
        from uwbswarm.coop import ClusterStatus, Loss, initial_positions, solve_cluster

        # ClusterStatus -> the FixStatus code of the same meaning (unobservable has its own).
        codes = {
            int(ClusterStatus.OK): int(FixStatus.OK),
            int(ClusterStatus.NOT_CONVERGED): int(FixStatus.NOT_CONVERGED),
            int(ClusterStatus.UNOBSERVABLE): _UNOBSERVABLE,
        }
        assert self._coop is not None
        cfg = self.config
        rows = {tag: i for i, tag in enumerate(tag_ids.tolist()) if solved[i]}
        cluster, ranges, inter = self._coop.cluster(list(rows), t)
        joint: BoolArray = np.zeros(len(tag_ids), dtype=bool)
        if not cluster:
            return joint
        ids = np.array(cluster, dtype=np.int64)
        x0 = np.full((len(cluster), 3), np.nan)
        if self._tracks is not None:
            predicted = self._tracks.predicted(ids, t)
            if predicted is not None:
                x0 = predicted
        for i, tag in enumerate(cluster):
            if not np.isfinite(x0[i]).all():
                x0[i] = self._coop.previous(tag, t, cfg.max_gap_s)
        missing = ~np.isfinite(x0).all(axis=1)
        if missing.any():
            x0[missing] = initial_positions(self.anchors, ranges, inter, sigma=cfg.sigma_m)[missing]
        fix = solve_cluster(
            self.anchors,
            ranges,
            inter,
            x0=x0,
            sigma=cfg.sigma_m,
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
            out.status[row] = codes[int(fix.status[c])]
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
        fixes : tuple of TagFix, in the frame's tag order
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
        start = time.perf_counter()
        if self._coop is not None:
            self._coop.remember(tag_ids, ranges, peers, t)
        fix, solved = self._solve(tag_ids, ranges, t)
        done_solve = time.perf_counter()
        rates = self._rates(tag_ids, t)
        status = [_STATUS_WORDS[code] for code in fix.status.tolist()]
        n_used = fix.n_used
        velocities: FloatArray | None = None
        if self._tracks is not None:
            # Ranges the robust solver excluded are withheld from the filter too (when it ran).
            use = np.where(solved[:, None], fix.used, np.isfinite(ranges))
            step = self._tracks.step(tag_ids, t, ranges, fix.positions, fix.covariance, use, peers)
            positions, covariances, velocities = step.positions, step.covariance, step.velocities
            n_used = step.accepted
            for i in np.flatnonzero(~solved | ~step.started).tolist():
                if np.isfinite(positions[i, 0]):
                    status[i] = "ok" if n_used[i] > 0 else "coasting"
            source = "track"
        else:
            positions, covariances = fix.positions, fix.covariance
            source = "solver"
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
            np.full(k, int(FixStatus.OK), dtype=np.int64),
        )

    def fill(self, rows: BoolArray, fix: FixResult) -> None:
        self.positions[rows] = fix.positions
        self.covariance[rows] = fix.covariance
        self.used[rows] = fix.used
        self.n_used[rows] = fix.n_used
        self.status[rows] = fix.status


class _CoopMemory:
    """The latest anchor ranges of each tag and inter-UAV range of each pair, with their times (s).

    Plain dicts: a frame brings one tag (NODE frames) or a few, and the clusters are small, so a dict update
    and a graph walk over a handful of links cost less than any array bookkeeping would.
    """

    def __init__(self, n_anchors: int, window_s: float) -> None:
        self.n_anchors = n_anchors
        self.window_s = window_s
        self._ranges: dict[int, tuple[float, FloatArray]] = {}
        self._links: dict[tuple[int, int], tuple[float, float]] = {}
        self._solution: dict[int, tuple[float, FloatArray]] = {}

    def _fresh(self, t_seen: float, t: float) -> bool:
        return 0.0 <= t - t_seen <= self.window_s

    def remember(
        self, tag_ids: IntArray, ranges: FloatArray, peers: tuple[tuple[int, int, float], ...], t: float
    ) -> None:
        """Keep the frame's ranges; forget entries that fell out of the window (or lie in the future)."""
        for tag, row in zip(tag_ids.tolist(), ranges, strict=True):
            self._ranges[tag] = (t, row.copy())
        for tag, other, z in peers:
            if int(tag) != int(other) and z > 0.0:
                self._links[(int(tag), int(other))] = (t, float(z))
        self._ranges = {k: v for k, v in self._ranges.items() if self._fresh(v[0], t)}
        self._links = {k: v for k, v in self._links.items() if self._fresh(v[0], t)}

    def cluster(self, tags: list[int], t: float) -> tuple[list[int], FloatArray, FloatArray]:
        """Tags linked to ``tags`` through fresh inter-UAV ranges (with them), their (C, M) and (C, C) ranges.

        A tag with no fresh link to another fresh tag is left out; an empty list when none has one.
        """
        neighbours: dict[int, set[int]] = {}
        for (a, b), (t_seen, _z) in self._links.items():
            if self._fresh(t_seen, t) and a in self._ranges and b in self._ranges:
                neighbours.setdefault(a, set()).add(b)
                neighbours.setdefault(b, set()).add(a)
        seen: set[int] = set()
        order: list[int] = []
        for tag in tags:
            if tag in seen or tag not in neighbours:
                continue
            stack = [tag]
            seen.add(tag)
            while stack:
                node = stack.pop()
                order.append(node)
                for nb in neighbours[node]:
                    if nb not in seen:
                        seen.add(nb)
                        stack.append(nb)
        index = {tag: i for i, tag in enumerate(order)}
        ranges = np.full((len(order), self.n_anchors), np.nan)
        for tag, i in index.items():
            ranges[i] = self._ranges[tag][1]
        inter = np.full((len(order), len(order)), np.nan)
        for (a, b), (_t, z) in self._links.items():
            if a in index and b in index:
                inter[index[a], index[b]] = z
        return order, ranges, inter

    def previous(self, tag: int, t: float, max_gap_s: float) -> FloatArray:
        """The tag's last joint position if not older than ``max_gap_s``, else NaN (3,)."""
        last = self._solution.get(tag)
        if last is None or not 0.0 <= t - last[0] <= max_gap_s:
            return np.full(3, np.nan)
        return last[1]

    def remember_solution(self, tags: list[int], positions: FloatArray, t: float) -> None:
        for tag, pos in zip(tags, positions, strict=True):
            if np.isfinite(pos).all():
                self._solution[tag] = (t, pos.copy())
