"""The real-time pipeline: bytes -> frames -> ranges -> fixes (solve, track) -> sinks, timed per stage.

The solve is per UAV, or with ``EstimatorConfig(coop=True)`` (``live --coop``) joint over the UAVs linked by
recent inter-UAV ranges (:mod:`~uwbswarm.live.estimate`); its time is the ``solve`` stage either way.

:class:`Pipeline` is driven chunk by chunk (:meth:`Pipeline.feed`), so the same object serves a serial
port, a pseudo-terminal, a replay and a test that feeds bytes by hand; :func:`run_live` is the loop over a
:mod:`~uwbswarm.live.sources` source with a duration and a stop event. Everything runs in the caller's
thread: one frame is decoded, solved, tracked and published before the next chunk is read, which keeps the
latency from a frame's last byte to its fix at the cost of the stages alone (no queue to wait in). The
stages of each frame are timed with ``time.perf_counter`` into :class:`~uwbswarm.live.records.StageTiming`.

Anchor positions come from the anchors table or, when the device reports them, from SETTING_FRAME0 (the table
wins when both exist; a disagreement is logged). Frames that arrive before any anchor is known are counted
in :attr:`PipelineStats.frames_without_anchors`. Ranges find their anchor by the range contract's
``anchor_id`` (:mod:`~uwbswarm.live.ranges`: LinkTrack anchor A_j is j + 1 in ANCHOR_FRAME0), and a range
to an anchor the table lacks ends the run with a :class:`~uwbswarm.errors.ConfigError`. A bias table
(``live --biases``, :mod:`uwbswarm.io.biases`) is subtracted from every range before it is solved; live
frames carry no channel, so only its rows for every channel apply.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import BinaryIO

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import ConfigError
from uwbswarm.estimate import plausible_max_range
from uwbswarm.io.biases import RangeBiases
from uwbswarm.io.tables import Anchors
from uwbswarm.live.estimate import Estimator, EstimatorConfig
from uwbswarm.live.ranges import FrameRanges, anchors_from_setting, frame_ranges, rows_ranges
from uwbswarm.live.records import FixBatch, LinkState, LinkStatus, StageTiming
from uwbswarm.live.sinks import Sink
from uwbswarm.live.sources import Chunk, LinkSource, RangeRows
from uwbswarm.protocol import SettingFrame0, StreamDecoder, StreamStats
from uwbswarm.protocol.ranges import RANGING_FRAMES
from uwbswarm.protocol.view import View

__all__ = ["Pipeline", "PipelineStats", "RunSummary", "run_live"]

log = logging.getLogger(__name__)

#: Ranges after which live checks its anchors' units against them, as solve does before solving: 100
#: ranges come within the first second of a LinkTrack tag, and the longest of them tells metres from mm.
UNITS_CHECK_RANGES = 100


# Anchors reported by the device that differ from the table by more than this are logged (m).
_ANCHOR_MISMATCH_M = 0.05


@dataclass(slots=True)
class PipelineStats:
    """Counters and per-stage times of a run (mutable; read a copy through :meth:`Pipeline.stats`).

    Attributes
    ----------
    chunks, bytes_in, frames, ranging_frames, fixes : int
    frames_without_anchors : int
        Ranging frames dropped because no anchor position was known yet.
    dropped_ranges : int
        Ranges left out of the per-frame matrix (a (tag, anchor) pair repeated in one frame).
    gross_ranges : int
        Ranges dropped before solving as impossible: not positive, or longer than the modules' rated range
        plus the anchor layout's extent (:func:`uwbswarm.estimate.plausible_max_range`).
    anchor_pairs, tag_ranges : int
        Inter-node ranges of a bag replay between two nodes of the anchors table (no tag to place), and
        ranges of a bag replay that involve a tag.
    timings : list of StageTiming
        One per ranging frame (the last ``keep`` only).
    """

    chunks: int = 0
    bytes_in: int = 0
    frames: int = 0
    ranging_frames: int = 0
    fixes: int = 0
    frames_without_anchors: int = 0
    dropped_ranges: int = 0
    gross_ranges: int = 0
    anchor_pairs: int = 0
    tag_ranges: int = 0
    timings: list[StageTiming] = field(default_factory=list)


@dataclass(frozen=True, slots=True)
class RunSummary:
    """How a :func:`run_live` ended.

    Attributes
    ----------
    reason : str
        ``duration``, ``stopped`` or ``ended`` (the source ran out).
    elapsed_s : float, s
    frames, fixes : int
    latency_ms : (3,) median, p99 and max of the last-byte-to-publish latency, ms (NaN without frames)
    stages_ms : dict of str to float
        Median time of each stage (decode, ranges, solve, track, publish), ms.
    statuses : tuple of LinkStatus
        Every link-state change, in order.
    sigma_m : float, m
        The range noise scale in use at the end (NaN before the anchors were known).
    sigma_measured : bool
        Whether that scale was measured from the run's residuals (else the prior or the stated ``--sigma``).
    notes : tuple of str
        Defaults the run took that a user should know of (the side of coplanar anchors).
    gross_ranges : int
        Ranges dropped before solving as impossible (:attr:`PipelineStats.gross_ranges`).
    stream : str
        What the decoder met beyond frames (:meth:`uwbswarm.protocol.StreamStats.anomalies`; '' if none).
    """

    reason: str
    elapsed_s: float
    frames: int
    fixes: int
    latency_ms: tuple[float, float, float]
    statuses: tuple[LinkStatus, ...]
    stages_ms: dict[str, float] = field(default_factory=dict)
    sigma_m: float = math.nan
    sigma_measured: bool = False
    notes: tuple[str, ...] = ()
    gross_ranges: int = 0
    stream: str = ""


class Pipeline:
    """Decode, solve, track and publish, one chunk of bytes at a time.

    Parameters
    ----------
    sinks : sequence of Sink
    anchors : Anchors, optional
        The anchor table; without one, anchors must come from the device's SETTING_FRAME0.
    config : EstimatorConfig
        Solver method, tracking, range sigma.
    record : BinaryIO, optional
        Every byte read is written here unchanged (a raw capture for ``replay:``).
    keep_timings : int
        How many per-frame timings :attr:`stats` keeps.
    clock : callable returning ``time.perf_counter`` seconds
    view : View or str
        ANCHOR_FRAME0 view: ``vendor`` (default, a device's stream: tag = id byte, 0xFF blocks left out) or
        ``positional`` (block k is tag k + 1, for the Zhang 2025 captures); see :mod:`uwbswarm.protocol.view`.
    """

    def __init__(
        self,
        sinks: Sequence[Sink],
        anchors: Anchors | None = None,
        config: EstimatorConfig | None = None,
        record: BinaryIO | None = None,
        keep_timings: int = 100_000,
        clock: Callable[[], float] = time.perf_counter,
        view: View | str = View.VENDOR,
        biases: RangeBiases | None = None,
    ) -> None:
        self.sinks = list(sinks)
        self._biases = biases
        self.config = config if config is not None else EstimatorConfig()
        self._decoder = StreamDecoder()
        self._record = record
        self._keep = keep_timings
        self._view = View.parse(view)
        self._clock = clock
        self._t0 = clock()
        self._seq = 0
        self._stats = PipelineStats()
        self._table = anchors
        self._estimator: Estimator | None = None
        self._max_range = float("inf")
        # The longest range so far and how many, for the units check (_check_units).
        self._longest, self._seen = 0.0, 0
        self.anchor_ids: npt.NDArray[np.int64] | None = None
        self.anchor_positions: FloatArray | None = None
        if anchors is not None:
            self._set_anchors(anchors.ids, anchors.positions, anchors.covariance)

    @property
    def stats(self) -> PipelineStats:
        """The counters so far (the live object; do not modify)."""
        return self._stats

    @property
    def sigma_m(self) -> float:
        """The range noise scale in use, m (NaN until anchors are known)."""
        return math.nan if self._estimator is None else self._estimator.sigma_m

    @property
    def sigma_measured(self) -> bool:
        """True once the scale in use was measured from the run's residuals."""
        return self._estimator is not None and self._estimator.sigma_measured

    @property
    def decoder_stats(self) -> StreamStats:
        """The byte-stream decoder's counters so far."""
        return self._decoder.stats

    @property
    def notes(self) -> tuple[str, ...]:
        """Defaults the estimator took from the anchors (a horizontal plane: tags above it), and the common
        range bias: stated, or what was measured of it."""
        said = []
        if self.config.tag_bias:
            said.append(f"{self.config.tag_bias:g} m taken off every anchor range (--tag-bias)")
        common = None if self._estimator is None else self._estimator.common_bias
        if common is not None:
            found = ", ".join(
                f"{t} {b:+.2f} +- {sd:.2f} m" for t, (b, sd, _) in sorted(common.standing().items())
            )
            said.append(
                "range bias common to each tag's links, measured as the run goes and taken off its ranges: "
                f"{'tag ' + found if found else 'no tag determined'}; where the ranges do not determine it, "
                f"its prior {common.prior_mean:+g} +- {common.prior_sigma:g} m less what they say against it "
                "(--tag-bias states it)"
            )
        if self._estimator is not None and self.anchor_ids is not None:
            said.extend(self._estimator.anchor_misfits(self.anchor_ids))
        if self._estimator is not None and self._estimator.link_sigma_measured:
            said.append(self._estimator.link_sigma_note())
        learned = {} if self._estimator is None else self._estimator.learned_q()
        if learned:
            found = ", ".join(f"tag {t} {q:.2g}" for t, q in sorted(learned.items()))
            said.append(
                f"tracker process noise q learned from the innovations of each tag's latest ranges (m²/s³): "
                f"{found} (--q states it)"
            )
        if self._estimator is not None and self._estimator.side_is_default:
            said.append(
                "all anchors lie in one horizontal plane: tags are taken above it (--side below overrides)"
            )
        return tuple(said)

    def elapsed(self) -> float:
        """Seconds since the pipeline was made (the ``t`` of its records)."""
        return self._clock() - self._t0

    def _set_anchors(
        self, ids: npt.ArrayLike, positions: npt.ArrayLike, covariance: FloatArray | None = None
    ) -> None:
        order = np.argsort(np.asarray(ids))
        self.anchor_ids = np.asarray(ids, dtype=np.int64)[order]
        self.anchor_positions = np.asarray(positions, dtype=np.float64)[order]
        cov = None if covariance is None else np.asarray(covariance, dtype=np.float64)[order]
        # A bias table calibrated the ranges: no common bias is measured on top of it, and what it leaves of
        # the tags' is taken off (their own delays, when it holds the anchors' alone).
        if self._biases is not None and self.config.bias_mean is not None:
            raise ConfigError(
                "--bias-mean with --biases: live measures no common bias on top of a bias table"
            )
        left = None if self._biases is None else self._biases.tag_delay_left(self.anchor_ids)
        calibrated = left is not None and self.config.tag_bias is None
        config = dataclasses.replace(self.config, tag_bias=left) if calibrated else self.config
        self._estimator = Estimator(self.anchor_positions, config, anchor_covariance=cov)
        self._max_range = plausible_max_range(self.anchor_positions)
        for sink in self.sinks:
            announce = getattr(sink, "set_anchors", None)
            if announce is not None:
                announce(self.anchor_ids, self.anchor_positions)

    def _device_anchors(self, frame: SettingFrame0) -> None:
        ids, positions = anchors_from_setting(frame)
        if len(ids) == 0:
            return
        if self._table is None:
            if self.anchor_positions is None or not np.array_equal(positions, self.anchor_positions):
                log.info(
                    "anchors from SETTING_FRAME0: %s (%d ranging frames before them not solved)",
                    ids.tolist(),
                    self._stats.frames_without_anchors,
                )
                self._set_anchors(ids, positions)
            return
        common, mine, theirs = np.intersect1d(self._table.ids, ids, return_indices=True)
        gap = np.abs(self._table.positions[mine] - positions[theirs])
        if common.size and np.max(gap) > _ANCHOR_MISMATCH_M:
            log.warning(
                "the device reports anchors %s at %s, which differ from the anchors table",
                common.tolist(),
                positions[theirs].tolist(),
            )

    def feed(self, chunk: Chunk) -> list[FixBatch]:
        """Process one chunk: each frame it completes is solved, tracked and published; return the batches."""
        if self._record is not None:
            self._record.write(chunk.data)
        self._stats.chunks += 1
        self._stats.bytes_in += len(chunk.data)
        start = self._clock()
        frames = self._decoder.feed(chunk.data)
        decode_s = (self._clock() - start) / max(len(frames), 1)
        batches = []
        for frame in frames:
            self._stats.frames += 1
            batch = self._frame(frame, chunk.arrival, decode_s)
            if batch is not None:
                batches.append(batch)
        return batches

    def _frame(self, frame: object, arrival: float, decode_s: float) -> FixBatch | None:
        if isinstance(frame, SettingFrame0):
            self._device_anchors(frame)
            return None
        t_ranges = self._clock()
        if not isinstance(frame, RANGING_FRAMES):
            return None
        self._stats.ranging_frames += 1
        if self._estimator is None or self.anchor_ids is None:
            if self._stats.frames_without_anchors == 0:
                # Information, not a warning: a device sends its SETTING_FRAME0 within a second or two, and
                # when none comes the run stops with an error that says what to do.
                log.info(
                    "ranging frames arrive before any anchor position: waiting for the device's "
                    "SETTING_FRAME0 (or give an anchors table, --anchors)"
                )
            self._stats.frames_without_anchors += 1
            return None
        fr = frame_ranges(frame, self.anchor_ids, self._view)
        if fr is None:
            return None
        device_t = None if fr.local_time_ms is None else fr.local_time_ms / 1000.0
        return self._publish(fr, type(frame).__name__, arrival, device_t, decode_s, t_ranges)

    def feed_rows(self, rows: RangeRows) -> FixBatch | None:
        """Process the ranges of one bag message time (a bag replay's event); return its batch."""
        self._stats.chunks += 1
        self._stats.frames += 1
        self._stats.ranging_frames += 1
        t_ranges = self._clock()
        if self._estimator is None or self.anchor_ids is None:
            self._stats.frames_without_anchors += 1
            return None
        a_in, b_in = np.isin(rows.node_a, self.anchor_ids), np.isin(rows.node_b, self.anchor_ids)
        self._stats.anchor_pairs += int(np.sum(a_in & b_in))
        self._stats.tag_ranges += int(np.sum(~(a_in & b_in))) + int(rows.tag_id.size)
        fr = rows_ranges(rows, self.anchor_ids)
        if fr is None:
            return None
        return self._publish(fr, "bag", rows.arrival, rows.t, 0.0, t_ranges)

    def _check_units(self, ranges: FloatArray) -> None:
        """Once :data:`UNITS_CHECK_RANGES` ranges have come, the anchors against them as ``solve`` checks
        them (:func:`uwbswarm.pipeline.solve.unit_mismatch`): anchors in mm against ranges in m stop the run
        with one line, rather than run on with every fix TOO_FEW_RANGES."""
        if self._seen >= UNITS_CHECK_RANGES or self.anchor_positions is None:
            return
        ok = ranges[np.isfinite(ranges) & (ranges > 0.0)]
        if not ok.size:
            return
        self._longest, self._seen = max(self._longest, float(ok.max())), self._seen + int(ok.size)
        if self._seen >= UNITS_CHECK_RANGES:
            from uwbswarm.pipeline.solve import unit_mismatch

            where = "the anchors table (--anchors)" if self._table is not None else "the device's anchors"
            for said in unit_mismatch(np.array([self._longest]), self.anchor_positions, where):
                log.warning("%s", said)

    def _publish(
        self,
        fr: FrameRanges,
        kind: str,
        arrival: float,
        device_t: float | None,
        decode_s: float,
        t_ranges: float,
    ) -> FixBatch:
        assert self._estimator is not None and self.anchor_ids is not None
        self._check_units(fr.ranges)
        # A stated common bias first: a range no longer than it is no range either. (One measured as the run
        # goes is the estimator's.)
        bias = self.config.tag_bias or 0.0
        stated = fr.ranges - bias if bias else fr.ranges
        gross = (stated <= 0.0) | (fr.ranges > self._max_range)  # NaN compares False
        if gross.any():
            self._stats.gross_ranges += int(gross.sum())
        if gross.any() or bias:
            fr = dataclasses.replace(fr, ranges=np.where(gross, np.nan, stated))
        if bias and fr.peers:
            # Alike radios: a tag-tag range carries the stated bias too (as solve takes it off).
            fr = dataclasses.replace(fr, peers=tuple((a, b, z - bias) for a, b, z in fr.peers))
        if self._biases is not None:
            fr = self._unbiased(fr)
        self._stats.dropped_ranges += fr.dropped
        t_solve = self._clock()
        fixes, solve_s, track_s = self._estimator.estimate(
            fr.tag_ids, fr.ranges, arrival - self._t0, device_t, self.anchor_ids, fr.peers
        )
        t_publish = self._clock()
        timing = StageTiming(decode_s, t_solve - t_ranges, solve_s, track_s, 0.0, t_publish - arrival)
        batch = FixBatch(self._seq, arrival - self._t0, kind, fixes, timing, arrival, device_t)
        self._seq += 1
        for sink in self.sinks:
            sink.publish(batch)
        done = self._clock()
        timing = StageTiming(decode_s, t_solve - t_ranges, solve_s, track_s, done - t_publish, done - arrival)
        self._stats.fixes += len(fixes)
        self._stats.timings.append(timing)
        if len(self._stats.timings) > self._keep:
            del self._stats.timings[: len(self._stats.timings) - self._keep]
        return batch

    def _unbiased(self, fr: FrameRanges) -> FrameRanges:
        """The frame's ranges minus the bias table's offsets (anchor-tag links and tag-tag peers)."""
        assert self._biases is not None and self.anchor_ids is not None
        k, m = fr.ranges.shape
        tags = np.repeat(fr.tag_ids, m)
        offsets = self._biases.link_correction(tags, np.tile(self.anchor_ids, k), None, self.anchor_ids)
        offsets = offsets.reshape(k, m)
        peers = fr.peers
        if peers:
            a = np.array([p[0] for p in peers])
            b = np.array([p[1] for p in peers])
            no = np.zeros(len(peers), dtype=bool)
            d = (
                self._biases.node_correction(a, no, None, self.anchor_ids)
                + self._biases.node_correction(b, no, None, self.anchor_ids)
                + self._biases.common(None, len(peers))
            )
            peers = tuple((p[0], p[1], p[2] - float(x)) for p, x in zip(peers, d, strict=True))
        return dataclasses.replace(fr, ranges=fr.ranges - offsets, peers=peers)

    def flush(self) -> list[FixBatch]:
        """Process the frames the decoder still holds (one held for confirmation, at the end of a source)."""
        start = self._clock()
        frames = self._decoder.flush()
        decode_s = (self._clock() - start) / max(len(frames), 1)
        batches = []
        for frame in frames:
            self._stats.frames += 1
            batch = self._frame(frame, time.perf_counter(), decode_s)
            if batch is not None:
                batches.append(batch)
        return batches

    def link_status(self, status: LinkStatus) -> None:
        """Pass a link-state change to every sink."""
        for sink in self.sinks:
            sink.status(status)

    def close(self) -> None:
        """Close every sink and flush the recording."""
        for sink in self.sinks:
            sink.close()
        if self._record is not None:
            self._record.flush()


def _percentiles(timings: list[StageTiming]) -> tuple[float, float, float]:
    if not timings:
        return (float("nan"),) * 3  # type: ignore[return-value]
    lat = np.array([t.latency for t in timings]) * 1e3
    return float(np.median(lat)), float(np.percentile(lat, 99)), float(lat.max())


def run_live(
    source: LinkSource,
    pipeline: Pipeline,
    duration_s: float | None = None,
    stop: threading.Event | None = None,
    until_frames: int | None = None,
) -> RunSummary:
    """Feed ``source`` into ``pipeline`` until the duration, the stop event, a frame count or the source ends.

    The sinks are not closed here (the caller owns them: :meth:`Pipeline.close`).
    """
    if duration_s is not None and not duration_s > 0:
        raise ConfigError(f"--duration {duration_s} s; expected > 0")
    stop = stop if stop is not None else threading.Event()
    start = time.monotonic()
    statuses: list[LinkStatus] = []
    reason = "ended"
    timer: threading.Timer | None = None
    if duration_s is not None:
        # Reads block for at most 50 ms, so a timer that sets the stop flag ends the run on time.
        timer = threading.Timer(duration_s, stop.set)
        timer.daemon = True
        timer.start()
    events = source.events(stop)
    try:
        for event in events:
            if isinstance(event, LinkStatus):
                statuses.append(event)
                pipeline.link_status(event)
                if event.state is LinkState.ENDED:
                    pipeline.flush()  # the source is done: what the decoder holds is complete
                    break
                continue
            if isinstance(event, RangeRows):
                pipeline.feed_rows(event)
            else:
                pipeline.feed(event)
            if until_frames is not None and pipeline.stats.ranging_frames >= until_frames:
                reason = "frames"
                break
        if stop.is_set():
            reason = (
                "duration" if duration_s is not None and time.monotonic() - start >= duration_s else "stopped"
            )
    finally:
        if timer is not None:
            timer.cancel()
        if hasattr(events, "close"):
            events.close()  # release the port now, not when the generator is collected
    elapsed = time.monotonic() - start
    end = LinkStatus(pipeline.elapsed(), LinkState.ENDED, source.port, f"run ended ({reason})")
    if not statuses or statuses[-1].state is not LinkState.ENDED:
        statuses.append(end)
        pipeline.link_status(end)
    stats = pipeline.stats
    stages = {
        name: float(np.median([getattr(t, name) for t in stats.timings]) * 1e3) if stats.timings else math.nan
        for name in ("decode", "ranges", "solve", "track", "publish")
    }
    return RunSummary(
        reason,
        elapsed,
        stats.ranging_frames,
        stats.fixes,
        _percentiles(stats.timings),
        tuple(statuses),
        stages,
        pipeline.sigma_m,
        pipeline.sigma_measured,
        (*pipeline.notes, *([behind] if (behind := getattr(source, "behind", "")) else [])),
        stats.gross_ranges,
        pipeline.decoder_stats.anomalies(),
    )
