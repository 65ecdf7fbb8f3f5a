"""One frame's ranges to each UAV's fix: a batched robust solve, and the constant-velocity EKF of each UAV.

For a frame with ranges of K tags to M anchors:

1. **solve** in one batched call of :func:`uwbswarm.solvers.solve` (``method``, default ``auto``:
   Gauss-Newton with chi-square fault detection and exclusion) the tags that need a per-epoch fix: every
   tag without tracking (``--track none``, the fix is the output); with tracking, the tags that have no
   live track yet (the fix starts the track), or every tag with ``screen`` (tracked tags start their
   iteration at the track's prediction and the filter gets only the ranges the solver kept).
2. **track** (``--track ekf``, :mod:`uwbswarm.tracking.bank`): each tag's filter is predicted to the frame
   time and updated range by range, each range gated by its normalised innovation; inter-UAV ranges of
   NODE frames update the reporting UAV against the other's track. The published fix is the filtered
   position and velocity with the filter's covariance; ``n_used`` counts the ranges the filter accepted and
   the status is ``ok`` (or ``coasting`` when every range was gated out). A tag silent for longer than
   ``max_gap_s`` starts a new track.

Solving only to start tracks keeps the cost of a 30-tag frame near a millisecond (the filter's gate does the
per-range screening); ``screen`` adds the robust solve of every tag to each frame (see
``benchmarks/bench_live_latency.py --screen``).

The frame time is the device's ``local_time`` when the frame has one (its clock is the ranging clock), else
the arrival time of the frame's last byte.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from uwbswarm.choice import Choice
from uwbswarm.errors import ConfigError
from uwbswarm.live.records import TagFix
from uwbswarm.solvers import FixResult, FixStatus, Method, solve
from uwbswarm.tracking.bank import TrackBank

__all__ = ["Estimator", "EstimatorConfig", "TrackMode"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

# Weight of the newest interval in the per-tag rate estimate (exponential moving average).
_RATE_SMOOTHING = 0.1
# Step tolerance of the live solve, m: far below UWB noise; the default 1e-7 m costs iterations for nothing.
_LIVE_TOL_M = 1e-4


class TrackMode(Choice):
    """Filtering after the per-epoch solve."""

    __label__ = "track mode"

    NONE = "none"
    EKF = "ekf"


@dataclass(frozen=True, slots=True)
class EstimatorConfig:
    """How fixes are made.

    Attributes
    ----------
    method : str
        A :class:`uwbswarm.solvers.Method` value.
    track : TrackMode
    sigma_m : float, m
        Range standard deviation.
    accel_psd : float, m²/s³
        Acceleration noise power spectral density of the constant-velocity model.
    max_gap_s : float, s
        A tag silent for longer starts a new track.
    screen : bool
        With tracking: also solve every tracked tag at every frame and give its filter only the ranges the
        robust solver kept (costs the solve; by default the filter's own chi-square gate screens them).
    """

    method: str = "auto"
    track: TrackMode = TrackMode.EKF
    sigma_m: float = 0.1
    accel_psd: float = 1.0
    max_gap_s: float = 2.0
    screen: bool = False

    def __post_init__(self) -> None:
        Method.parse(self.method)
        object.__setattr__(self, "track", TrackMode.parse(self.track))
        if not self.sigma_m > 0:
            raise ConfigError(f"range sigma {self.sigma_m} m; expected > 0")
        if not self.accel_psd >= 0:
            raise ConfigError(f"acceleration PSD {self.accel_psd} m²/s³; expected >= 0")
        if not self.max_gap_s > 0:
            raise ConfigError(f"track gap {self.max_gap_s} s; expected > 0")


#: FixStatus code -> the status word of a fix (``ok``, ``too-few-ranges``...).
_STATUS_WORDS = {int(s): s.name.lower().replace("_", "-") for s in FixStatus}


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
        for group in (solved & ~has_track, solved & has_track):
            if not group.any():
                continue
            start = None if x0 is None or not has_track[group].all() else x0[group]
            fix = solve(
                self.anchors, ranges[group], method=cfg.method, sigma=cfg.sigma_m, x0=start, tol=_LIVE_TOL_M
            )
            out.fill(group, fix)
        return out, solved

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
            Inter-UAV ranges of the frame (used by the filters; the per-epoch solve uses anchors only).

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
