"""Cross-checks between the copies the Zhang dataset keeps of the same numbers.

Each check reports a :class:`~uwbswarm.io.zhang.dataset.Problem` per file that disagrees (kind
``mismatch``, or ``bad-frame`` for a frame without its 55 00 ... EE envelope) and never raises, so the reader
can show every disagreement instead of silently preferring one copy:

=====================================  ===================================================================
check                                  rule
=====================================  ===================================================================
raw frame vs Dis_anchor_label          dis0..dis7 of block u-1 (by position) == column u, for every UAV u
Dis_label_label vs Position_label      pairwise distances of the fixes, to ``INTER_ATOL_CM``
flight stacks vs per-point files       ``stack[..., p-1]`` == point p (uint16 exactly, doubles exactly)
flight hex vs per-point frames         this channel's own 896-byte frames == the per-point frames
cumulative prefix                      the earlier channels' frames at the start of the flight hex file
static capture                         at least one complete ANCHOR_FRAME0 in the stream
=====================================  ===================================================================
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt

from uwbswarm.io.zhang import frames as _frames
from uwbswarm.io.zhang import layout as L
from uwbswarm.io.zhang.dataset import ProblemKind, StaticCapture
from uwbswarm.io.zhang.model import Flight, FlightStack, pairwise_distances

__all__ = ["INTER_ATOL_CM", "CrossChecker"]

#: Tolerance between Dis_label_label and the pairwise distances of Position_label (cm); the authors' files
#: agree to rounding error.
INTER_ATOL_CM = 1e-6

_Report = Callable[[ProblemKind, str, "str | None", str, bool], None]


def _first_difference(a: npt.NDArray[np.generic], b: npt.NDArray[np.generic]) -> str:
    diff = ~np.isclose(a.astype(np.float64), b.astype(np.float64), rtol=0.0, atol=0.0, equal_nan=True)
    where = tuple(int(i) for i in np.argwhere(diff)[0])
    return f"{int(diff.sum())} of {diff.size} values differ, first at index {where}: {a[where]} vs {b[where]}"


class CrossChecker:
    """Runs the checks and reports through ``report(kind, rel_path, variable, message, raises=False)``."""

    def __init__(self, report: _Report, full: Callable[[str], str]) -> None:
        self._report = report
        self._full = full
        self.checked = 0

    def _mismatch(self, spec: L.FileSpec, message: str, kind: ProblemKind = ProblemKind.MISMATCH) -> None:
        self._report(kind, spec.path, spec.variable, f"{self._full(spec.path)}: {message}", False)

    def flight(self, flight: Flight) -> None:
        """Every check of one flight that has measurements."""
        self._frames_vs_matrices(flight)
        for (p, c), m in sorted(flight.measurements.items()):
            self.checked += 1
            want = pairwise_distances(m.fixes_cm)
            if not np.allclose(m.inter_cm, want, rtol=0.0, atol=INTER_ATOL_CM, equal_nan=True):
                spec = L.point_file(flight.environment, flight.name, p, c, L.Kind.INTER)
                worst = float(np.nanmax(np.abs(m.inter_cm - want)))
                self._mismatch(
                    spec,
                    f"variable {spec.variable!r} differs from the pairwise distances of "
                    f"Position_label_ch{c} by up to {worst:.6g} cm",
                )
        for c, stack in sorted(flight.stacks.items()):
            self._stack_vs_points(flight, c, stack)

    def _frames_vs_matrices(self, flight: Flight) -> None:
        keys = sorted(flight.measurements)
        if not keys:
            return
        data = b"".join(flight.measurements[k].frame for k in keys)
        offsets, dis, _ = _frames.decode_stream(data)
        decoded = {
            int(o) // L.FRAME_BYTES: dis[i] for i, o in enumerate(offsets) if int(o) % L.FRAME_BYTES == 0
        }
        for i, (p, c) in enumerate(keys):
            m = flight.measurements[(p, c)]
            hex_spec = L.point_file(flight.environment, flight.name, p, c, L.Kind.HEX)
            if i not in decoded:
                head, tail = m.frame[:2].hex(" "), f"{m.frame[-1]:02x}"
                self._mismatch(
                    hex_spec,
                    f"variable {hex_spec.variable!r} is not one ANCHOR_FRAME0: starts "
                    f"{head}, ends {tail}; expected 55 00 ... ee",
                    ProblemKind.BAD_FRAME,
                )
                continue
            # UAV u is block u-1 by position, whatever its id byte says.
            positional = decoded[i][: m.uavs].T
            if not np.array_equal(positional, m.dis_cm):
                rng = L.point_file(flight.environment, flight.name, p, c, L.Kind.RANGES)
                self._mismatch(
                    rng,
                    f"variable {rng.variable!r} differs from the dis fields of the raw frame "
                    f"{hex_spec.path.rsplit('/', 1)[-1]} (blocks by position): "
                    f"{_first_difference(m.dis_cm, positional)}",
                )

    def _stack_vs_points(self, flight: Flight, c: int, stack: FlightStack) -> None:
        e, name = flight.environment, flight.name
        arrays = (
            (L.Kind.RANGES, stack.dis_cm, "dis_cm"),
            (L.Kind.FIXES, stack.fixes_cm, "fixes_cm"),
            (L.Kind.INTER, stack.inter_cm, "inter_cm"),
        )
        for kind, full, attr in arrays:
            spec = L.flight_file(e, name, c, kind)
            bad = []
            for p in flight.points:
                m = flight.measurements.get((p, c))
                if m is None or p > stack.points:
                    continue
                mine = full[..., p - 1]
                theirs = getattr(m, attr)
                if mine.shape != theirs.shape or not np.array_equal(mine, theirs, equal_nan=True):
                    bad.append(p)
            if bad:
                self._mismatch(
                    spec, f"variable {spec.variable!r} differs from the per-point files at points {bad}"
                )
        spec = L.flight_file(e, name, c, L.Kind.HEX)
        bad = [
            p
            for p in flight.points
            if (p, c) in flight.measurements
            and p <= stack.points
            and stack.frame(p) != flight.measurements[(p, c)].frame
        ]
        if bad:
            self._mismatch(
                spec,
                f"variable {spec.variable!r}: the channel's own frames (last {stack.points} of the "
                f"file) differ from the per-point frames at points {bad}",
            )

    def cumulative_prefix(
        self, spec: L.FileSpec, prefix: bytes, earlier: Sequence[FlightStack | None], count: int
    ) -> None:
        """The first ``count`` blocks of a cumulative hex file must be the earlier channels' own frames."""
        if len(earlier) != count or any(s is None for s in earlier):
            return  # an earlier channel failed to read; that problem is already reported
        want = b"".join(s.frames for s in earlier if s is not None)
        if prefix != want:
            chans = [s.channel for s in earlier if s is not None]
            size = len(want) // count
            parts = [
                chans[i]
                for i in range(count)
                if prefix[i * size : (i + 1) * size] != want[i * size : (i + 1) * size]
            ]
            self._mismatch(
                spec,
                f"variable {spec.variable!r}: the cumulative part does not repeat the frames of "
                f"channel(s) {parts}",
            )

    def static(self, spec: L.FileSpec, capture: StaticCapture) -> None:
        """A static capture must hold at least one complete frame."""
        self.checked += 1
        if len(capture.offsets) == 0:
            self._mismatch(
                spec,
                f"variable {spec.variable!r}: no complete ANCHOR_FRAME0 in {len(capture.data)} bytes",
                ProblemKind.BAD_FRAME,
            )
