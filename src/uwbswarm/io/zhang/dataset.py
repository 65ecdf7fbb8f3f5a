"""The whole dataset object, its static ranging captures, and the problems found while reading it.

:class:`ZhangDataset` is what :func:`~uwbswarm.io.zhang.reader.read_dataset` returns and
:func:`~uwbswarm.io.zhang.writer.write_dataset` takes: environments (anchors, flights; see
:mod:`uwbswarm.io.zhang.model`), the static ranging tests of ``Technical_validation/Range_error`` as
:class:`StaticCapture` objects (raw bytes plus every decoded ANCHOR_FRAME0, blocks by position), and a tuple
of :class:`Problem` (empty for a sound dataset).
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray, IntArray
from uwbswarm.errors import DatasetError
from uwbswarm.io.zhang import frames as _frames
from uwbswarm.io.zhang.layout import STATIC_TRUE_M, Propagation, Site
from uwbswarm.io.zhang.model import Environment, Flight, cm_to_m

__all__ = ["Problem", "ProblemKind", "StaticCapture", "ZhangDataset"]

U16Array = npt.NDArray[np.uint16]


class ProblemKind(enum.StrEnum):
    """What kind of problem a dataset check found."""

    MISSING_FILE = "missing-file"
    MISSING_VARIABLE = "missing-variable"
    SHAPE = "shape"
    DTYPE = "dtype"
    UNREADABLE = "unreadable"
    BAD_FRAME = "bad-frame"
    MISMATCH = "mismatch"
    LAYOUT = "layout"
    #: A position that is not finite or lies beyond the rated range of the anchors (MAX_POSITION_MARGIN_M).
    VALUE = "value"


@dataclass(frozen=True, slots=True)
class Problem:
    """One problem found in a dataset: the file (relative to the root), the variable and a sentence."""

    kind: ProblemKind
    path: str
    variable: str | None
    message: str

    def __str__(self) -> str:
        return self.message


@dataclass(frozen=True, slots=True)
class StaticCapture:
    """One static ranging capture ``data_hex{n}.mat``: raw serial bytes and their decoded ANCHOR_FRAME0s.

    Attributes
    ----------
    site, propagation : Site, Propagation
    channel : int
    distance : int
        Folder 1..7.
    capture : int
        File number 1..10.
    true_m : float, m
        True tag-anchor distance of the folder.
    data : bytes
        The capture as stored (it may start and end mid-frame).
    offsets : (n,) int64
        Byte offset of each complete frame found.
    dis_cm : (n, 30, M) uint16, cm
        All blocks' dis fields, by position.
    local_time_ms : (n,) int64, ms
    """

    site: Site
    propagation: Propagation
    channel: int
    distance: int
    capture: int
    true_m: float
    data: bytes
    offsets: IntArray
    dis_cm: U16Array
    local_time_ms: IntArray

    @property
    def range_m(self) -> FloatArray:
        """(n,) float64, m: block 0 dis0 of every frame (the authors' extraction); NaN where 0."""
        return cm_to_m(self.dis_cm[:, 0, 0])

    @property
    def all_ranges_m(self) -> FloatArray:
        """(n, 30, M) float64, m: every block's dis fields, NaN where 0 (the data fill only block 0)."""
        return cm_to_m(self.dis_cm)

    @property
    def error_m(self) -> FloatArray:
        """(n,) float64, m: range minus the true distance."""
        return self.range_m - self.true_m

    @classmethod
    def from_bytes(
        cls,
        site: Site | str,
        propagation: Propagation | str,
        channel: int,
        distance: int,
        capture: int,
        data: bytes,
        true_m: float | None = None,
    ) -> StaticCapture:
        """Decode a capture; ``true_m`` defaults to the dataset's distance of folder ``distance``."""
        s, prop = Site.parse(site), Propagation.parse(propagation)
        if true_m is None:
            table = STATIC_TRUE_M[s]
            if not 1 <= distance <= len(table):
                raise DatasetError(
                    f"static {s}: distance folder {distance} not in 1..{len(table)}; give true_m"
                )
            true_m = table[distance - 1]
        offsets, dis, local = _frames.decode_stream(bytes(data))
        return cls(s, prop, channel, distance, capture, float(true_m), bytes(data), offsets, dis, local)


@dataclass(frozen=True, slots=True)
class ZhangDataset:
    """A whole ``Data_set/``: environments, flights, static ranging tests and the problems found reading it.

    Attributes
    ----------
    environments : mapping index -> Environment
    static : tuple of StaticCapture
    problems : tuple of Problem
        Everything the reader found wrong, including cross-check mismatches (empty for the shared copy).
    root : Path or None
        Where it was read from.
    files_read : int
    """

    environments: Mapping[int, Environment] = field(default_factory=dict)
    static: tuple[StaticCapture, ...] = ()
    problems: tuple[Problem, ...] = ()
    root: Path | None = None
    files_read: int = 0

    @property
    def flights(self) -> tuple[Flight, ...]:
        """Every flight, by environment then name."""
        return tuple(
            f for e in sorted(self.environments) for _, f in sorted(self.environments[e].flights.items())
        )

    def flight(self, name: str) -> Flight:
        """A flight by folder name or label, case-insensitive (``'Flying_straight'`` or ``'straight'``)."""
        key = name.lower()
        for f in self.flights:
            if key in (f.name.lower(), f.label.lower()):
                return f
        raise DatasetError(f"no flight {name!r}; flights are {[f.name for f in self.flights]}")

    def environment_of(self, flight: Flight) -> Environment:
        """The environment a flight belongs to."""
        return self.environments[flight.environment]

    @property
    def mismatches(self) -> tuple[Problem, ...]:
        """The cross-check problems (frame vs matrix, stack vs per-point)."""
        return tuple(p for p in self.problems if p.kind is ProblemKind.MISMATCH)
