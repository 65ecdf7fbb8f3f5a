"""The main job on the built-in default: everything uwbswarm does, on simulated data, into one report.

Stages (each timed; the report says what ran, with which parameters and seeds):

1. **device**: an emulated LinkTrack streams ANCHOR_FRAME0 onto a pseudo-terminal, the recorder captures it,
   the capture is decoded in bulk into a range table checked against the emulated truth;
2. **Zhang campaign**: :func:`uwbswarm.sim.simulate_zhang_campaign` (both environments, four formations,
   7 UAVs x 30 points x 4 channels, static ranging tests), written by the dataset writer into a temporary
   ``Data_set/``, read back by the real reader (which decodes and cross-checks every raw frame), the raw
   frames decoded once more by :mod:`uwbswarm.protocol` and compared with the range matrices, then the
   whole analysis of :mod:`uwbswarm.analysis.campaign` against the simulated truth;
3. **seed 001**: :func:`uwbswarm.sim.simulate_tiers` (anchor separation study, vertical flight, field
   flight with GNSS and VIO), its flights split over worker processes.

Seeds: the device stage uses ``seed``, the Zhang campaign ``seed + 1``, the TIERS flights ``seed + 2 + i``
for the i-th flight group. The library never prints: progress goes through the ``progress`` wrapper and the
``on_stage`` callback the caller passes (the CLI draws tqdm bars on stderr).
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np

from uwbswarm.analysis.campaign import PREPROCESSED_METHODS, CampaignAnalysis, analyze_campaign
from uwbswarm.analysis.campaign_report import add_campaign_sections, best_estimators, campaign_results
from uwbswarm.analysis.capture import CaptureCheck, run_device_roundtrip
from uwbswarm.analysis.report import ReportBuilder, ReportPaths, Table
from uwbswarm.analysis.seed001 import add_tiers_sections, tiers_summary_rows, tiers_table
from uwbswarm.arrays import FloatArray
from uwbswarm.errors import ConfigError, DeviceError
from uwbswarm.io import InterRangeTable, TruthTable, ZhangDataset, read_dataset
from uwbswarm.protocol.bulk import decode_anchor_frames
from uwbswarm.sim import TiersCampaign, simulate_tiers, simulate_zhang_campaign, write_synthetic_dataset

__all__ = [
    "DEFAULT_SEED",
    "TRACKER_NOTE",
    "DemoResult",
    "Progress",
    "check_raw_frames",
    "device_tables",
    "run_demo",
    "run_tiers_parallel",
]

T = TypeVar("T")

#: Master seed of the demo; every stage derives its own seed from it.
DEFAULT_SEED = 2025
_QUICK_ZHANG_FLIGHTS = ("straight", "circle")
_QUICK_SEPARATIONS_M = (0.6, 4.0, 16.0)


class Progress(Protocol):
    """Wrap an iterable in a progress display (or not)."""

    def __call__(self, items: Iterable[T], desc: str, total: int | None = None) -> Iterator[T]: ...


def _no_progress(items: Iterable[T], desc: str, total: int | None = None) -> Iterator[T]:
    yield from items


def _counter(bar: Progress, desc: str) -> Callable[[int, int], None]:
    """A ``progress(done, total)`` callback (the io convention) that advances ``bar`` over ``total`` steps."""
    state: dict[str, Any] = {"seen": 0, "steps": None}

    def update(done: int, total: int) -> None:
        if state["steps"] is None:
            state["steps"] = iter(bar(range(total), desc, total))
        for _ in range(done - state["seen"]):
            next(state["steps"], None)
        state["seen"] = done
        if done >= total:
            for _ in state["steps"]:  # finish (and close) the bar
                pass

    return update


@dataclass(frozen=True, slots=True)
class DemoResult:
    """What :func:`run_demo` produced.

    Attributes
    ----------
    report : ReportPaths
    summary : Table
        The report's first table.
    tables : tuple of Table
        Further tables worth printing (the device stage's range table summary).
    timings_s : dict of str to float
        Wall time per stage (s); ``seed 001`` is the wait for its flights after the Zhang stage, which they
        overlap.
    results : dict
        JSON-ready figures written to ``summary.json``.
    total_s : float
        Wall time of the whole demo (s).
    """

    report: ReportPaths
    summary: Table
    tables: tuple[Table, ...]
    timings_s: dict[str, float]
    results: dict[str, Any]
    total_s: float


def device_tables(check: CaptureCheck) -> tuple[Table, Table]:
    """The device stage as two tables: the round trip, and the range table summary per tag."""
    trip = Table(
        columns=("frames sent", "frames decoded", "bytes sent", "bytes received", "intact", "rate (Hz)"),
        rows=(
            (
                check.frames_sent,
                check.frames_decoded,
                check.bytes_sent,
                check.bytes_received,
                "yes" if check.intact else "NO",
                check.rate_hz,
            ),
        ),
        title="Emulated LinkTrack -> pseudo-terminal -> recorder -> bulk decoder",
        digits=1,
    )
    per_tag = Table(
        columns=("tag", "ranges", "mean error (m)", "median (m)", "std (m)", "p95 |error| (m)"),
        rows=tuple(
            (int(r.tag_id), int(r.ranges), r.mean_m, r.median_m, r.std_m, r.p95_m)
            for r in check.per_tag.itertuples()
        ),
        title="Decoded range table: range minus true distance per tag (8 anchors)",
    )
    return trip, per_tag


def check_raw_frames(ds: ZhangDataset) -> tuple[int, int]:
    """Decode every per-point raw frame with the bulk decoder and compare with the range matrix.

    Returns
    -------
    (frames, mismatches) : tuple of int
        Frames decoded, and frames whose blocks 0..K-1 (positional view) differ from ``Dis_anchor_label``.
    """
    frames = mismatches = 0
    for flight in ds.flights:
        for m in flight.measurements.values():
            dec = decode_anchor_frames(m.frame)
            frames += len(dec)
            k = m.dis_cm.shape[1]
            if len(dec) != 1 or not np.array_equal(dec.dis_cm[0, :k, :].T, m.dis_cm):
                mismatches += 1
    return frames, mismatches


def _truth_arrays(root: Path, ds: ZhangDataset) -> tuple[dict[str, FloatArray], dict[str, FloatArray]]:
    """Read ``Synthetic_truth/`` back: true positions (P, C, K, 3), UAV-UAV ranges (P, C, K, K) per flight."""
    truth: dict[str, FloatArray] = {}
    inter: dict[str, FloatArray] = {}
    for f in ds.flights:
        tpath = root / "Synthetic_truth" / f"{f.name}_truth.csv"
        ipath = root / "Synthetic_truth" / f"{f.name}_inter_ranges.csv"
        if not tpath.is_file():
            continue
        pts = np.asarray(f.points)
        tags = np.arange(1, f.uavs + 1)
        tt = TruthTable.read(tpath)
        truth[f.name] = np.stack(
            [
                TruthTable(tt.frame[tt.frame["channel"] == c].reset_index(drop=True)).to_array(pts, tags)
                for c in f.channels
            ],
            axis=1,
        )
        if ipath.is_file():
            it = InterRangeTable.read(ipath)
            inter[f.name] = np.stack(
                [
                    InterRangeTable(it.frame[it.frame["channel"] == c].reset_index(drop=True)).to_array(
                        pts, tags
                    )
                    for c in f.channels
                ],
                axis=1,
            )
    return truth, inter


def _tiers_job(args: tuple[int, tuple[str, ...], tuple[float, ...], bool, bool]) -> TiersCampaign:
    seed, flights, separations, field, quick = args
    return simulate_tiers(seed, quick=quick, flights=list(flights), separations_m=separations, field=field)


def _tiers_jobs(seed: int, quick: bool) -> list[tuple[int, tuple[str, ...], tuple[float, ...], bool, bool]]:
    flights: tuple[str, ...] = (
        ("vertical", "square5") if quick else ("vertical", "square5", "square10", "square20")
    )
    seps: tuple[float, ...] = _QUICK_SEPARATIONS_M if quick else (0.6, 1.2, 3.0, 4.0, 12.0, 16.0)
    return [(seed + i, (f,), seps, i == 0, quick) for i, f in enumerate(flights)]


class _TiersRun:
    """The TIERS flights, started in worker processes (so that they overlap other stages) or run later."""

    def __init__(self, seed: int, quick: bool, workers: int | None) -> None:
        self.jobs = _tiers_jobs(seed, quick)
        n = min(len(self.jobs), workers if workers is not None else (os.cpu_count() or 1))
        self.pool = ProcessPoolExecutor(max_workers=n, mp_context=get_context("spawn")) if n > 1 else None
        self.futures = [self.pool.submit(_tiers_job, j) for j in self.jobs] if self.pool is not None else []

    def close(self) -> None:
        """Stop the workers (pending flights are cancelled)."""
        if self.pool is not None:
            self.pool.shutdown(wait=False, cancel_futures=True)

    def result(self, progress: Progress | None = None) -> TiersCampaign:
        bar = progress or _no_progress
        try:
            if self.pool is None:
                parts = [_tiers_job(j) for j in bar(self.jobs, "seed 001 flights", len(self.jobs))]
            else:
                parts = [f.result() for f in bar(self.futures, "seed 001 flights", len(self.futures))]
        finally:
            if self.pool is not None:
                self.pool.shutdown(cancel_futures=True)
        return TiersCampaign(tuple(e for p in parts for e in p.experiments), parts[0].field)


def run_tiers_parallel(
    seed: int,
    quick: bool = False,
    workers: int | None = None,
    progress: Progress | None = None,
) -> TiersCampaign:
    """:func:`uwbswarm.sim.simulate_tiers`, one flight per task, over up to ``workers`` processes.

    Flight group i uses seed ``seed + i``; the field experiment runs with the first group. With one worker
    (or one CPU) everything runs in this process, giving the same numbers.
    """
    return _TiersRun(seed, quick, workers).result(progress)


def _open_counter(bar: Progress, desc: str) -> tuple[Callable[[], None], Callable[[], None]]:
    """``(step, close)`` for a loop of unknown length shown by ``bar`` (a bar that counts up)."""
    steps = iter(bar(iter(int, 1), desc, None))  # iter(int, 1): 0, 0, 0 ... until closed

    def step() -> None:
        next(steps, None)

    def close() -> None:
        closer = getattr(steps, "close", None)
        if closer is not None:
            closer()

    return step, close


#: Why the per-channel Kalman filter and RTS smoother on the fixes score worse than the robust fixes
#: they start from in the synthetic campaign (the numbers are in each flight's table).
TRACKER_NOTE = (
    "Why the Kalman filter and the RTS smoother score worse than the robust fixes they filter here: in the "
    "synthetic campaign each UAV's true position at each point is its planned point plus a deviation drawn "
    "independently at every point (bias plus 0.3-0.9 m Gaussian spread, fitted from the real flights, see "
    "uwbswarm.sim.zhang_synth.PLAN_DEVIATION). A constant-velocity model has nothing to predict across such "
    "jumps, and its process noise, taken from the smooth plan, pulls each estimate towards its neighbours, "
    "that is towards the plan rather than the true position. The whole-flight smoother wins for other "
    "reasons: it fuses the 4 channels of a point (32 ranges per fix), calibrates per-link range offsets and "
    "self-scales its weak motion prior. On flights that move smoothly (the seed-001 flights, "
    "benchmarks/bench_async.py) the trackers beat per-fix solutions."
)


def _zhang_stage(
    seed: int,
    quick: bool,
    bar: Progress,
    say: Callable[[str], None],
    timings: dict[str, float],
    keep_data: Path | None = None,
) -> tuple[CampaignAnalysis, dict[str, Any]]:
    t0 = time.perf_counter()
    say("simulating the Zhang et al. campaign (both environments)")
    flights: Sequence[str] | None = _QUICK_ZHANG_FLIGHTS if quick else None
    campaign = simulate_zhang_campaign(seed, quick=quick, flights=flights)
    timings["zhang simulate"] = time.perf_counter() - t0
    with tempfile.TemporaryDirectory(prefix="uwbswarm-demo-") as tmp:
        root = (keep_data if keep_data is not None else Path(tmp)) / "Data_set"
        if keep_data is not None and root.exists():
            raise ConfigError(f"--keep-data {keep_data}: {root} exists already; give an empty or new folder")
        t0 = time.perf_counter()
        where = str(root) if keep_data is not None else f"a temporary folder ({root}, removed at the end)"
        say(f"writing the synthetic Data_set ({'quick' if quick else 'full'}) to {where}")
        written = write_synthetic_dataset(root, campaign, progress=_counter(bar, "writing Data_set"))
        timings["zhang write"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        say("reading it back with the dataset reader")
        ds = read_dataset(root, progress=_counter(bar, "reading Data_set"))
        frames, mismatches = check_raw_frames(ds)
        truth, inter = _truth_arrays(root, ds)
        timings["zhang read"] = time.perf_counter() - t0
        info = {
            "data_set": str(root) if keep_data is not None else None,
            "files": len(written.files),
            "reader_problems": len(ds.problems),
            "frames": frames,
            "frame_mismatches": mismatches,
            "static_captures": len(ds.static),
        }
    t0 = time.perf_counter()
    say("running every method on every flight")

    def wrap(items: Sequence[Any], desc: str) -> Iterable[Any]:
        return bar(items, desc, len(items))

    ca = analyze_campaign(
        ds,
        source="synthetic Zhang campaign",
        truth=truth,
        inter=inter,
        sigma_m=0.1,
        # Quick mode re-runs two methods on the preprocessed ranges instead of four.
        preprocessed_methods=("anchor-ref", "robust") if quick else PREPROCESSED_METHODS,
        progress=wrap,
    )
    timings["zhang analysis"] = time.perf_counter() - t0
    return ca, info


def run_demo(
    output: str | Path,
    quick: bool = False,
    seed: int = DEFAULT_SEED,
    progress: Progress | None = None,
    on_stage: Callable[[str], None] | None = None,
    workers: int | None = None,
    keep_data: str | Path | None = None,
) -> DemoResult:
    """Run the demo and write its report into ``output``.

    Parameters
    ----------
    output : path
        Report folder (created).
    quick : bool
        Reduced sizes for CI: a shorter emulator stream, one Zhang flight per environment and small static
        tests, three anchor separations and two TIERS flights at 3 m/s.
    seed : int
        Master seed.
    progress : callable, optional
        ``progress(items, desc, total)`` wraps long loops (e.g. in a tqdm bar).
    on_stage : callable, optional
        Called with a short text when a stage starts.
    workers : int, optional
        Processes for the TIERS flights (default: the CPU count).
    keep_data : path, optional
        Write the synthetic ``Data_set/`` (and ``Synthetic_truth/``) into this folder and keep it; by default
        it goes to a temporary folder that is removed at the end.
    """
    t_start = time.perf_counter()
    bar = progress or _no_progress
    say = on_stage or (lambda _text: None)
    timings: dict[str, float] = {}
    tables: list[Table] = []
    summary_rows: list[tuple[object, ...]] = []
    results: dict[str, Any] = {}
    # Quick mode (CI) draws the same figures at a lower resolution: rendering is a third of its time.
    fig_step, fig_close = _open_counter(bar, "drawing figures")
    rb = ReportBuilder(
        output,
        title="uwbswarm demo: UWB cooperative positioning of a UAV cluster",
        dpi=60 if quick else 100,
        on_figure=lambda _name: fig_step(),
    )
    rb.add_paragraph_top(
        "Everything on this page was produced by `uwbswarm demo` on simulated data with fixed seeds "
        f"(master seed {seed}{', quick mode' if quick else ''}); no hardware and no download. Errors of the "
        "Zhang campaign are against the simulated true positions, in the authors' metric sqrt(|e|²/3) "
        "(their Eq. 10) unless stated. UAVs (tags) are numbered 1..7 and anchors 1..8 (the dataset's "
        "A0..A7) everywhere on this page, as in the range and estimate tables."
    )

    # Stage 1: the device path. A system without pseudo-terminals (e.g. Windows) cannot run it; the demo then
    # says so in its summary and goes on with the rest.
    say("emulating a LinkTrack on a pseudo-terminal and recording it")
    t0 = time.perf_counter()
    duration = 0.5 if quick else 1.0
    check: CaptureCheck | None = None
    skipped = ""
    try:
        with tempfile.TemporaryDirectory(prefix="uwbswarm-demo-") as tmp:
            check = run_device_roundtrip(Path(tmp), duration_s=duration, tags=4, seed=seed)
    except (DeviceError, OSError) as err:
        skipped = f"not run: {err}"
    timings["device"] = time.perf_counter() - t0
    device_items: list[Table | str] = []
    if check is None:
        device_items.append(f"The device round trip was {skipped}.")
        summary_rows.append(("device round trip", skipped, "–"))
        results["device"] = {"skipped": skipped}
    else:
        trip, per_tag = device_tables(check)
        tables += [trip, per_tag]
        device_items += [trip, per_tag]
        summary_rows.append(
            (
                "device round trip",
                f"{check.frames_decoded}/{check.frames_sent} frames decoded, intact: "
                f"{'yes' if check.intact else 'NO'}",
                f"range error mean {check.overall.mean_m:.3f} m, std {check.overall.std_m:.3f} m",
            )
        )
        results["device"] = {
            "frames_sent": check.frames_sent,
            "frames_decoded": check.frames_decoded,
            "intact": check.intact,
            "range_error": {k: getattr(check.overall, k) for k in ("count", "mean_m", "std_m", "p95_m")},
        }

    # Stage 3 starts first in worker processes (quick mode: in-process later, cheaper than starting workers),
    # so that the TIERS flights overlap the Zhang stage.
    t_tiers = time.perf_counter()
    tiers_run = _TiersRun(seed + 2, quick, 1 if quick else workers)

    # Stage 2: the Zhang campaign through the real file formats.
    try:
        ca, info = _zhang_stage(
            seed + 1, quick, bar, say, timings, None if keep_data is None else Path(keep_data)
        )
    except BaseException:
        tiers_run.close()
        raise
    results["zhang_io"] = info
    summary_rows.append(
        (
            "synthetic Zhang Data_set",
            f"{info['files']} files written and read back, {info['static_captures']} static captures",
            f"{info['frames']} raw frames decoded, {info['frame_mismatches']} mismatches, "
            f"{info['reader_problems']} reader problems",
        )
    )
    preprocessed = {p.flight: p.analysis for p in ca.preprocessing}
    for fa in ca.flights:
        ls = fa.result("anchor-ref").metrics.authors.mean
        best = min(fa.results, key=lambda r: r.metrics.authors.mean)
        extra = [r for r in (fa.results) if r.spec.key in ("robust", "coop", "flight")]
        pre = preprocessed.get(fa.flight.name)
        figures = []
        for r in extra:
            figures.append(f"{r.spec.label} {r.metrics.authors.mean:.3f} m")
            if (
                r.spec.key == "robust"
                and pre is not None
                and any(p.spec.key == "robust" for p in pre.results)
            ):
                # Raw ranges carry the channels' biases; the static tests' bias compensation removes them.
                figures[-1] += f" ({pre.result('robust').metrics.authors.mean:.3f} m on preprocessed ranges)"
        summary_rows.append(
            (
                f"{fa.flight.environment.split(' ')[0]} {fa.flight.label}",
                f"{len(fa.results)} methods x "
                f"{fa.flight.shape[0] * fa.flight.shape[1] * fa.flight.shape[2]} fixes",
                f"authors' LS {ls:.3f} m; "
                + ", ".join(figures)
                + f"; best {best.spec.label} {best.metrics.authors.mean:.3f} m",
            )
        )

    # Stage 3: seed 001.
    t0 = time.perf_counter()
    say("simulating the seed 001 experiments (anchor separation, vertical flight, GNSS/VIO)")
    tiers = tiers_run.result(bar)
    timings["seed 001"] = time.perf_counter() - t0  # the wait after the Zhang stage (they overlap)
    timings_note = time.perf_counter() - t_tiers
    summary_rows += tiers_summary_rows(tiers)

    t0 = time.perf_counter()
    say("writing the report")
    summary = Table(
        columns=("stage", "what ran", "key figures"), rows=tuple(summary_rows), title=("Demo summary")
    )
    rb.set_summary(summary)
    rb.add_list_top(
        "What this page shows",
        [
            "First, per simulated Zhang flight: the planned points and the estimates of every UAV (top and "
            "side view), the formation against the plan at four points, the error along the flight and its "
            "CDF; then each flight's table of every method.",
            "Then formation keeping, the Fig. 11 style comparison, the static ranging tests and what "
            "preprocessing changes; then the seed-001 (TIERS) experiments and the device path (emulated "
            "LinkTrack, pseudo-terminal, recorder, decoder). Long tables are folded: click to open.",
        ],
    )
    rb.add_list_top(
        "Which estimator is best where",
        [
            *best_estimators(ca),
            "The Kalman filter and RTS smoother on the per-fix solutions score worse than the robust fixes "
            "here because the synthetic UAVs leave their plan independently at every point (see the note "
            "under each flight's table); on the smoothly flown seed-001 flights tracking helps.",
        ],
    )
    add_campaign_sections(rb, ca, f"synthetic Zhang campaign, seed {seed + 1}", tracker_note=TRACKER_NOTE)
    add_tiers_sections(rb, tiers, seed + 2, note=", quick: 3 m/s cruise" if quick else "")
    sec = rb.section(
        "Device path",
        "An emulated LinkTrack (built-in moving scene: 4 tags among the 8 outdoor Zhang anchors, "
        f"Gaussian range noise 0.05 m, seed {seed}) streamed {duration:g} s of ANCHOR_FRAME0 at its real "
        "rate onto a pseudo-terminal; the recorder captured it through pyserial exactly as from a real "
        "module, and the capture was decoded in bulk (positional view) into a tidy range table.",
    )
    for item in device_items:
        if isinstance(item, Table):
            rb.add_table(sec, item)
        else:
            rb.add_paragraph(sec, item)
    fig_close()
    results["zhang"] = campaign_results(ca)
    results["seed001"] = tiers_table(tiers).as_records()
    timings["report"] = time.perf_counter() - t0
    total = time.perf_counter() - t_start
    meta = {
        "seed": seed,
        "quick": quick,
        "duration": f"{total:.1f} s",
        "seed 001 wall time (overlapping the Zhang stage)": f"{timings_note:.1f} s",
    }
    paths = rb.write(summary={"timings_s": timings, **results}, meta=meta)
    return DemoResult(
        report=paths,
        summary=summary,
        tables=tuple(tables),
        timings_s=timings,
        results=results,
        total_s=time.perf_counter() - t_start,
    )
