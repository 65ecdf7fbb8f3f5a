"""The main job on the built-in default: everything uwbswarm does, on simulated data, into one report.

Stages (each timed; the report says what ran, with which parameters and seeds):

1. device: an emulated LinkTrack streams ANCHOR_FRAME0 onto a pseudo-terminal, the recorder captures it and
   the capture is decoded in bulk into a range table checked against the emulated truth;
2. more stages are added by :func:`run_demo` as the simulation and solver packages provide them.

The library never prints: progress goes through the ``progress`` wrapper and ``on_stage`` callback the
caller passes (the CLI draws tqdm bars on stderr).
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, TypeVar

from uwbswarm.analysis.capture import CaptureCheck, run_device_roundtrip
from uwbswarm.analysis.report import ReportBuilder, ReportPaths, Table

__all__ = ["DEFAULT_SEED", "DemoResult", "Progress", "device_tables", "run_demo"]

T = TypeVar("T")

#: Master seed of the demo; every stage derives its own seed from it.
DEFAULT_SEED = 2025


class Progress(Protocol):
    """Wrap an iterable in a progress display (or not)."""

    def __call__(self, items: Iterable[T], desc: str, total: int | None = None) -> Iterator[T]: ...


def _no_progress(items: Iterable[T], desc: str, total: int | None = None) -> Iterator[T]:
    yield from items


@dataclass(frozen=True, slots=True)
class DemoResult:
    """What :func:`run_demo` produced.

    Attributes
    ----------
    report : ReportPaths
    summary : Table
        The report's first table.
    tables : tuple of Table
        Further tables worth printing (e.g. the range table summary of the device stage).
    timings_s : dict of str to float
        Wall time per stage (s).
    results : dict
        JSON-ready figures written to ``summary.json``.
    """

    report: ReportPaths
    summary: Table
    tables: tuple[Table, ...]
    timings_s: dict[str, float]
    results: dict[str, Any]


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


def run_demo(
    output: str | Path,
    quick: bool = False,
    seed: int = DEFAULT_SEED,
    progress: Progress | None = None,
    on_stage: Callable[[str], None] | None = None,
) -> DemoResult:
    """Run the demo and write its report into ``output``.

    Parameters
    ----------
    output : path
        Report folder (created).
    quick : bool
        Reduced sizes (shorter emulator stream, fewer Monte Carlo runs) for CI.
    seed : int
        Master seed.
    progress : callable, optional
        ``progress(items, desc, total)`` wraps long loops (e.g. in a tqdm bar).
    on_stage : callable, optional
        Called with a short text when a stage starts.
    """
    bar = progress or _no_progress
    say = on_stage or (lambda _text: None)
    timings: dict[str, float] = {}
    tables: list[Table] = []
    rb = ReportBuilder(output, title="uwbswarm demo: UWB cooperative positioning of a UAV cluster")
    rb.add_paragraph_top(
        "Everything on this page was produced by `uwbswarm demo` on simulated data with fixed seeds "
        f"(master seed {seed}{', quick mode' if quick else ''}); no hardware and no download."
    )
    summary_rows: list[tuple[object, ...]] = []
    results: dict[str, Any] = {}

    # Stage 1: the device path.
    say("emulating a LinkTrack on a pseudo-terminal and recording it")
    t0 = time.perf_counter()
    duration = 0.5 if quick else 1.0
    with tempfile.TemporaryDirectory(prefix="uwbswarm-demo-") as tmp:
        for _ in bar([0], "device round trip", 1):
            check = run_device_roundtrip(Path(tmp), duration_s=duration, tags=4, seed=seed)
    timings["device"] = time.perf_counter() - t0
    trip, per_tag = device_tables(check)
    tables += [trip, per_tag]
    sec = rb.section(
        "Device path",
        "An emulated LinkTrack (built-in moving scene: 4 tags among the 8 outdoor Zhang anchors, "
        f"Gaussian range noise 0.05 m, seed {seed}) streamed {duration:g} s of ANCHOR_FRAME0 at its real "
        "rate onto a pseudo-terminal; the recorder captured it through pyserial exactly as from a real "
        "module, and the capture was decoded in bulk (positional view) into a tidy range table.",
    )
    rb.add_table(sec, trip)
    rb.add_table(sec, per_tag)
    summary_rows.append(
        (
            "device round trip",
            f"{check.frames_decoded}/{check.frames_sent} frames decoded, "
            f"intact: {'yes' if check.intact else 'NO'}",
            f"range error mean {check.overall.mean_m:.3f} m, std {check.overall.std_m:.3f} m",
        )
    )
    results["device"] = {
        "frames_sent": check.frames_sent,
        "frames_decoded": check.frames_decoded,
        "intact": check.intact,
        "range_error": {k: getattr(check.overall, k) for k in ("count", "mean_m", "std_m", "p95_m")},
    }

    summary = Table(columns=("stage", "result", "figures"), rows=tuple(summary_rows), title="Demo summary")
    rb.set_summary(summary)
    meta = {"seed": seed, "quick": quick, "duration": f"{sum(timings.values()):.1f} s"}
    paths = rb.write(summary={"timings_s": timings, **results}, meta=meta)
    return DemoResult(report=paths, summary=summary, tables=tuple(tables), timings_s=timings, results=results)
