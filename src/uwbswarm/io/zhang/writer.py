"""Write a :class:`~uwbswarm.io.zhang.dataset.ZhangDataset` in exactly the Zhang 2025 ``Data_set/`` layout.

Folder and file names, variable names, MATLAB classes and units are those of :mod:`uwbswarm.io.zhang.layout`
(uint16 centimetre ranges and anchors, double centimetre fixes, double metre trajectories, char N×2 hex
frames), written as compressed v5 MAT-files (MATLAB's default), so
:func:`~uwbswarm.io.zhang.reader.read_dataset`, :func:`scipy.io.loadmat` and the authors' MATLAB scripts
read them.

By default the flight-level hex files repeat the authors' accumulation (the file of the j-th channel holds the
frames of channels 1..j), so that their scripts see the same bytes as in the published data. Per-point
``Position_Label`` files are written with the canonical ``Position_label_chN.mat`` spelling (the one
lower-case per-point file of the shared copy is not reproduced).

Typical use with synthetic data::

    env = Environment.from_si(0, anchors_m, {"Flying_sim": Flight.from_si(0, "Flying_sim", planned, ranges)})
    write_dataset(root, ZhangDataset({0: env}))
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import numpy.typing as npt

from uwbswarm.errors import DatasetError
from uwbswarm.io.mat import save_mat
from uwbswarm.io.zhang import frames as _frames
from uwbswarm.io.zhang import layout as L
from uwbswarm.io.zhang.dataset import ZhangDataset
from uwbswarm.io.zhang.model import Flight, FlightStack

__all__ = ["write_dataset"]

_Job = tuple[str, dict[str, npt.NDArray[np.generic]]]


def _flight_stacks(flight: Flight) -> dict[int, FlightStack]:
    """The flight's stacks, built from the per-point files for any channel that has none."""
    stacks = dict(flight.stacks)
    for c in flight.channels:
        if c in stacks:
            continue
        pts = [p for p in flight.points if (p, c) in flight.measurements]
        if pts != list(range(1, len(pts) + 1)):
            raise DatasetError(
                f"{flight.name}: channel {c} has points {pts}; a flight-level stack needs points 1..P"
            )
        stacks[c] = FlightStack.from_points(c, [flight.measurements[(p, c)] for p in pts])
    return stacks


def _flight_jobs(flight: Flight, cumulative_hex: bool) -> list[_Job]:
    e, name = flight.environment, flight.name
    jobs: list[_Job] = []
    if flight.planned_m is not None:
        for k in range(flight.planned_m.shape[1]):
            spec = L.planned_file(e, name, k + 1)
            jobs.append((spec.path, {spec.variable: np.ascontiguousarray(flight.planned_m[:, k, :].T)}))
    for (p, c), m in sorted(flight.measurements.items()):
        values = {
            L.Kind.HEX: _frames.bytes_to_chars(m.frame),
            L.Kind.RANGES: m.dis_cm,
            L.Kind.INTER: m.inter_cm,
            L.Kind.FIXES: m.fixes_cm,
        }
        for kind, value in values.items():
            spec = L.point_file(e, name, p, c, kind)
            jobs.append((spec.path, {spec.variable: value}))
    stacks = _flight_stacks(flight)
    written = b""
    for c in sorted(stacks):
        s = stacks[c]
        # The authors' accumulator was never reset between channels: keep that, unless asked not to.
        written = written + s.frames if cumulative_hex else s.frames
        values = {
            L.Kind.HEX: _frames.bytes_to_chars(written),
            L.Kind.RANGES: s.dis_cm,
            L.Kind.INTER: s.inter_cm,
            L.Kind.FIXES: s.fixes_cm,
        }
        for kind, value in values.items():
            spec = L.flight_file(e, name, c, kind)
            jobs.append((spec.path, {spec.variable: value}))
    return jobs


def write_dataset(
    root: str | Path,
    dataset: ZhangDataset,
    *,
    cumulative_hex: bool = True,
    static: bool = True,
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[Path, ...]:
    """Write ``dataset`` under ``root`` (the new ``Data_set/`` folder; created if needed).

    Parameters
    ----------
    root : path-like
    dataset : ZhangDataset
        Environments (anchors, flights) and static captures. Flights without flight-level stacks get them
        built from their per-point measurements (points 1..P of each channel).
    cumulative_hex : bool
        Reproduce the cumulative flight-level hex files of the published data (default True).
    static : bool
        Also write the static ranging captures.
    workers : int, optional
        Threads writing files (default up to 4).
    progress : callable, optional
        ``progress(files_done, files_total)``, called from the calling thread as files are written (the
        convention of :func:`uwbswarm.io.read_dataset`).

    Returns
    -------
    tuple of Path
        Every file written.
    """
    root = Path(root)
    jobs: list[_Job] = []
    for e, env in sorted(dataset.environments.items()):
        spec = L.anchors_file(e)
        jobs.append((spec.path, {spec.variable: env.anchors_cm}))
        for _, flight in sorted(env.flights.items()):
            if flight.environment != e:
                raise DatasetError(
                    f"{flight.name}: flight of Environment{flight.environment} filed under {e}"
                )
            jobs.extend(_flight_jobs(flight, cumulative_hex))
    if static:
        for cap in dataset.static:
            spec = L.static_file(cap.site, cap.propagation, cap.channel, cap.distance, cap.capture)
            jobs.append((spec.path, {spec.variable: _frames.bytes_to_chars(cap.data)}))
    dup = [path for path, count in Counter(path for path, _ in jobs).items() if count > 1]
    if dup:
        raise DatasetError(f"{root}: two objects would write the same file {dup[0]}")
    n = max(1, min(4, os.cpu_count() or 1)) if workers is None else max(1, workers)
    written: list[Path] = []
    with ThreadPoolExecutor(n) as pool:
        for path in pool.map(lambda job: save_mat(root / job[0], job[1]), jobs):
            written.append(path)
            if progress is not None and (len(written) % 64 == 0 or len(written) == len(jobs)):
                progress(len(written), len(jobs))
    return tuple(written)
