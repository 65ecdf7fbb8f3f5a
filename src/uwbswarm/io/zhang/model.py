"""Typed, frozen objects for the Zhang et al. 2025 dataset, in SI units, built from its files or from arrays.

Each object keeps the values exactly as the files hold them (``*_cm`` fields: uint16 or double centimetres,
raw frame bytes), so that writing it back reproduces the files bit for bit, and exposes SI views as properties
(``ranges_m``, ``fixes_m``, ...). The ``from_si`` constructors go the other way for synthetic data: metres in,
file units computed once (ranges rounded to whole centimetres, as the LinkTrack reports them).

Shapes: P trajectory points, K UAVs (tags; 7 in the dataset), M = 8 anchors. Per point and channel the ranges
are ``(K, M)``; stacked over a flight, ``(P, K, M)``; NaN where the file holds 0 (no range).

The UAV-UAV distances of the dataset (``Dis_label_label``) are **not measured**: the authors computed them
from their own position fixes. They are exposed as ``inter_from_fixes_m`` and ``INTER_IS_MEASURED`` is False.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import numpy.typing as npt
import pandas as pd

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import DatasetError
from uwbswarm.io.tables import Anchors, RangeTable, TruthTable
from uwbswarm.io.zhang import frames as _frames
from uwbswarm.io.zhang.layout import ANCHOR_COUNT, FRAME_BYTES, Site

__all__ = [
    "INTER_IS_MEASURED",
    "Environment",
    "Flight",
    "FlightStack",
    "PointChannel",
    "cm_to_m",
    "m_to_cm_uint16",
    "pairwise_distances",
]

U16Array = npt.NDArray[np.uint16]

#: The dataset's UAV-UAV matrices are derived from the authors' fixes, never measured.
INTER_IS_MEASURED = False
_CM_PER_M = 100.0
#: Tag blocks in one ANCHOR_FRAME0 (so at most 30 UAVs).
_BLOCKS = 30


def cm_to_m(dis_cm: npt.NDArray[np.generic]) -> FloatArray:
    """Raw uint16 centimetres to metres, NaN where the value is 0 (no range)."""
    out = np.asarray(dis_cm, dtype=np.float64) / _CM_PER_M
    out[np.asarray(dis_cm) == 0] = np.nan
    return out


def m_to_cm_uint16(ranges_m: npt.ArrayLike, what: str = "ranges") -> U16Array:
    """Metres to the LinkTrack's whole centimetres (uint16); NaN or <= 0 becomes 0 (no range)."""
    r = np.asarray(ranges_m, dtype=np.float64)
    ok = np.isfinite(r) & (r > 0)
    cm = np.where(ok, np.rint(np.where(ok, r, 0.0) * _CM_PER_M), 0.0)
    if (cm > np.iinfo(np.uint16).max).any():
        raise DatasetError(
            f"{what}: a range of {float(r[ok].max()):.2f} m exceeds the uint16 cm limit 655.35 m"
        )
    return cm.astype(np.uint16)


def pairwise_distances(points: npt.ArrayLike) -> FloatArray:
    """``(..., K, 3) -> (..., K, K)`` Euclidean distances (what the authors' Distance_L_L_comput computes)."""
    p = np.asarray(points, dtype=np.float64)
    diff = p[..., :, None, :] - p[..., None, :, :]
    return np.asarray(np.sqrt(np.sum(diff * diff, axis=-1)), dtype=np.float64)


def _require_shape(what: str, array: npt.NDArray[np.generic], shape: tuple[int, ...], dtype: type) -> None:
    if array.shape != shape or array.dtype != np.dtype(dtype):
        raise DatasetError(
            f"{what}: array has shape {array.shape} {array.dtype}; expected {shape} {np.dtype(dtype).name}"
        )


@dataclass(frozen=True, slots=True)
class PointChannel:
    """One trajectory point measured on one channel: the four per-point files.

    Attributes
    ----------
    point : int
        Trajectory point, 1-based (``Flying_point{point}``).
    channel : int
        LinkTrack channel (2..5).
    dis_cm : (M, K) uint16, cm
        ``Dis_anchor_label_chN``: row a = anchor A(a+1), column u = UAV u+1; 0 = no range.
    fixes_cm : (K, 3) float64, cm
        ``Position_label_chN``: the authors' least-squares fixes.
    inter_cm : (K, K) float64, cm
        ``Dis_label_label_chN``: pairwise distances of the fixes (derived, not measured).
    frame : bytes
        The 896-byte ANCHOR_FRAME0 of ``data_hex_orgin_chN``; UAV u is block u-1 (by position).
    """

    point: int
    channel: int
    dis_cm: U16Array
    fixes_cm: FloatArray
    inter_cm: FloatArray
    frame: bytes

    INTER_IS_MEASURED: ClassVar[bool] = INTER_IS_MEASURED

    def __post_init__(self) -> None:
        what = f"point {self.point} channel {self.channel}"
        k = self.dis_cm.shape[1] if self.dis_cm.ndim == 2 else -1
        _require_shape(f"{what} dis_cm", self.dis_cm, (ANCHOR_COUNT, k), np.uint16)
        _require_shape(f"{what} fixes_cm", self.fixes_cm, (k, 3), np.float64)
        _require_shape(f"{what} inter_cm", self.inter_cm, (k, k), np.float64)
        if len(self.frame) != FRAME_BYTES:
            raise DatasetError(f"{what}: frame has {len(self.frame)} bytes; expected {FRAME_BYTES}")

    @property
    def uavs(self) -> int:
        """K, the number of UAVs."""
        return int(self.dis_cm.shape[1])

    @property
    def ranges_m(self) -> FloatArray:
        """(K, M) float64, m: anchor-UAV ranges, NaN where the file holds 0."""
        return cm_to_m(self.dis_cm.T)

    @property
    def fixes_m(self) -> FloatArray:
        """(K, 3) float64, m: the authors' fixes."""
        return self.fixes_cm / _CM_PER_M

    @property
    def inter_from_fixes_m(self) -> FloatArray:
        """(K, K) float64, m: UAV-UAV distances computed from the fixes (not measured)."""
        return self.inter_cm / _CM_PER_M

    def frame_dis_cm(self) -> U16Array:
        """(30, M) uint16, cm: the dis fields of every block of the raw frame, taken by position."""
        return _frames.positional_dis_cm(self.frame)

    @classmethod
    def from_si(
        cls,
        point: int,
        channel: int,
        ranges_m: npt.ArrayLike,
        fixes_m: npt.ArrayLike | None = None,
        frame: bytes | None = None,
    ) -> PointChannel:
        """Build from metres.

        Parameters
        ----------
        point, channel : int
        ranges_m : (K, M) float, m
            NaN (or <= 0) for no range; rounded to whole centimetres.
        fixes_m : (K, 3) float, m, optional
            Position fixes; NaN when omitted. The UAV-UAV matrix is computed from them, as the authors did.
        frame : bytes, optional
            The raw frame; by default an ANCHOR_FRAME0 carrying the ranges in blocks 0..K-1.
        """
        what = f"point {point} channel {channel}"
        r = np.asarray(ranges_m, dtype=np.float64)
        if r.ndim != 2 or r.shape[1] != ANCHOR_COUNT or not 1 <= r.shape[0] <= _BLOCKS:
            raise DatasetError(
                f"{what}: ranges_m has shape {r.shape}; expected (K, {ANCHOR_COUNT}) with K <= 30"
            )
        k = r.shape[0]
        dis_cm = np.ascontiguousarray(m_to_cm_uint16(r.T, what))
        fixes = np.full((k, 3), np.nan) if fixes_m is None else np.asarray(fixes_m, dtype=np.float64)
        if fixes.shape != (k, 3):
            raise DatasetError(f"{what}: fixes_m has shape {fixes.shape}; expected ({k}, 3)")
        fixes_cm = np.ascontiguousarray(fixes * _CM_PER_M)
        if frame is None:
            frame = _frames.encode_positional(dis_cm.T)
        return cls(point, channel, dis_cm, fixes_cm, pairwise_distances(fixes_cm), bytes(frame))


@dataclass(frozen=True, slots=True)
class FlightStack:
    """The flight-level files of one channel: the per-point arrays stacked over P points.

    Attributes
    ----------
    channel : int
    dis_cm : (M, K, P) uint16, cm
        ``Distance_anchor_label_chN``.
    fixes_cm : (K, 3, P) float64, cm
        ``position_label_chN``.
    inter_cm : (K, K, P) float64, cm
        ``Distance_label_label_chN`` (derived from the fixes).
    frames : bytes
        This channel's own P frames (896·P bytes), in point order, sliced out of the cumulative hex file.
    cumulative : bool
        Whether the hex file also held the earlier channels' frames first (the authors' files do).
    """

    channel: int
    dis_cm: U16Array
    fixes_cm: FloatArray
    inter_cm: FloatArray
    frames: bytes
    cumulative: bool = True

    def __post_init__(self) -> None:
        what = f"channel {self.channel} flight stack"
        if self.dis_cm.ndim != 3 or self.dis_cm.shape[0] != ANCHOR_COUNT:
            raise DatasetError(
                f"{what}: dis_cm has shape {self.dis_cm.shape}; expected ({ANCHOR_COUNT}, K, P)"
            )
        _, k, p = self.dis_cm.shape
        _require_shape(f"{what} dis_cm", self.dis_cm, (ANCHOR_COUNT, k, p), np.uint16)
        _require_shape(f"{what} fixes_cm", self.fixes_cm, (k, 3, p), np.float64)
        _require_shape(f"{what} inter_cm", self.inter_cm, (k, k, p), np.float64)
        if len(self.frames) != FRAME_BYTES * p:
            raise DatasetError(f"{what}: {len(self.frames)} frame bytes; expected {FRAME_BYTES} x {p}")

    @property
    def points(self) -> int:
        """P, the number of stacked points."""
        return int(self.dis_cm.shape[2])

    @property
    def ranges_m(self) -> FloatArray:
        """(P, K, M) float64, m; NaN where 0."""
        return cm_to_m(np.transpose(self.dis_cm, (2, 1, 0)))

    @property
    def fixes_m(self) -> FloatArray:
        """(P, K, 3) float64, m."""
        return np.transpose(self.fixes_cm, (2, 0, 1)) / _CM_PER_M

    @property
    def inter_from_fixes_m(self) -> FloatArray:
        """(P, K, K) float64, m (derived from the fixes, not measured)."""
        return np.transpose(self.inter_cm, (2, 0, 1)) / _CM_PER_M

    def frame(self, point: int) -> bytes:
        """The 896-byte frame of point ``point`` (1-based)."""
        if not 1 <= point <= self.points:
            raise DatasetError(f"channel {self.channel} flight stack: point {point} not in 1..{self.points}")
        return self.frames[FRAME_BYTES * (point - 1) : FRAME_BYTES * point]

    @classmethod
    def from_points(cls, channel: int, measurements: list[PointChannel]) -> FlightStack:
        """Stack per-point measurements (in the given order, points 1..P) as the authors' scripts do."""
        if not measurements:
            raise DatasetError(f"channel {channel}: no per-point measurements to stack")
        return cls(
            channel,
            np.stack([m.dis_cm for m in measurements], axis=2),
            np.stack([m.fixes_cm for m in measurements], axis=2),
            np.stack([m.inter_cm for m in measurements], axis=2),
            b"".join(m.frame for m in measurements),
        )


@dataclass(frozen=True, slots=True)
class Flight:
    """One flight: planned trajectory, per-point measurements and flight-level stacks.

    Attributes
    ----------
    environment : int
        ``Environment{e}`` number (0 outdoor, 1 indoor).
    name : str
        Folder name, e.g. ``'Flying_straight'``.
    planned_m : (P, K, 3) float64, m, or None
        ``Flying_path``: the pre-set trajectory the dataset uses as truth (None if the folder is absent).
    measurements : mapping (point, channel) -> PointChannel
        Whatever per-point files exist (empty when the measurements are not on disk).
    stacks : mapping channel -> FlightStack
    """

    environment: int
    name: str
    planned_m: FloatArray | None
    measurements: Mapping[tuple[int, int], PointChannel] = field(default_factory=dict)
    stacks: Mapping[int, FlightStack] = field(default_factory=dict)

    @property
    def label(self) -> str:
        """Short name: ``'straight'`` for ``Flying_straight``."""
        return self.name.removeprefix("Flying_")

    @property
    def points(self) -> tuple[int, ...]:
        """Measured points, sorted."""
        return tuple(sorted({p for p, _ in self.measurements}))

    @property
    def channels(self) -> tuple[int, ...]:
        """Measured channels, sorted."""
        return tuple(sorted({c for _, c in self.measurements} | set(self.stacks)))

    @property
    def uavs(self) -> int:
        """K, from the planned trajectory or else the measurements."""
        if self.planned_m is not None:
            return int(self.planned_m.shape[1])
        first = next(iter(self.measurements.values()), None)
        return 0 if first is None else first.uavs

    def measurement(self, point: int, channel: int) -> PointChannel:
        """The per-point measurement, or DatasetError listing what exists."""
        try:
            return self.measurements[(point, channel)]
        except KeyError:
            raise DatasetError(
                f"{self.name}: no measurement for point {point} channel {channel}; "
                f"points {list(self.points)}, channels {list(self.channels)}"
            ) from None

    def _stack(self, channel: int, attr: str) -> FloatArray:
        if not any(c == channel for _, c in self.measurements):
            raise DatasetError(f"{self.name}: no channel {channel}; channels {list(self.channels)}")
        rows = [getattr(self.measurements[(p, channel)], attr) for p in self.points if (p, channel) in self]
        return np.stack(rows)

    def __contains__(self, key: object) -> bool:
        return key in self.measurements

    def ranges_m(self, channel: int) -> FloatArray:
        """(P', K, M) float64, m: the per-point ranges of one channel over the measured points."""
        return self._stack(channel, "ranges_m")

    def fixes_m(self, channel: int) -> FloatArray:
        """(P', K, 3) float64, m: the authors' fixes of one channel over the measured points."""
        return self._stack(channel, "fixes_m")

    def range_table(self) -> RangeTable:
        """All channels as a tidy table: epoch (= point), tag_id (= UAV), anchor_id, channel, range_m."""
        frames = []
        for c in self.channels:
            pts = [p for p in self.points if (p, c) in self]
            if pts:
                t = RangeTable.from_array(
                    pts,
                    np.arange(1, self.uavs + 1),
                    np.arange(1, ANCHOR_COUNT + 1),
                    self.ranges_m(c),
                    channel=c,
                )
                frames.append(t.frame)
        cols = ["epoch", "tag_id", "anchor_id", "channel", "range_m"]
        frame = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame({c: [] for c in cols})
        return RangeTable.from_frame(frame[cols], source=f"{self.name} ranges")

    def truth_table(self) -> TruthTable:
        """The planned points as a truth table: epoch (= point 1..P), tag_id, x, y, z (m)."""
        if self.planned_m is None:
            raise DatasetError(f"{self.name}: no planned trajectory (Flying_path) was read")
        p, k, _ = self.planned_m.shape
        ep, tag = np.meshgrid(np.arange(1, p + 1), np.arange(1, k + 1), indexing="ij")
        xyz = self.planned_m.reshape(-1, 3)
        frame = pd.DataFrame(
            {"epoch": ep.ravel(), "tag_id": tag.ravel(), "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]}
        )
        return TruthTable.from_frame(frame, source=f"{self.name} truth")

    def fixes_table(self) -> pd.DataFrame:
        """The authors' fixes: columns epoch, tag_id, channel (int64), x, y, z (float64, m)."""
        rows = []
        for (p, c), m in sorted(self.measurements.items()):
            f = m.fixes_m
            rows.append(
                pd.DataFrame(
                    {
                        "epoch": p,
                        "tag_id": np.arange(1, m.uavs + 1),
                        "channel": c,
                        "x": f[:, 0],
                        "y": f[:, 1],
                        "z": f[:, 2],
                    }
                )
            )
        cols = ["epoch", "tag_id", "channel", "x", "y", "z"]
        if not rows:
            return pd.DataFrame(
                {c: pd.Series(dtype="int64" if i < 3 else "float64") for i, c in enumerate(cols)}
            )
        out = pd.concat(rows, ignore_index=True)[cols]
        return out.astype({"epoch": "int64", "tag_id": "int64", "channel": "int64"})

    @classmethod
    def from_measurements(
        cls,
        environment: int,
        name: str,
        planned_m: npt.ArrayLike | None,
        measurements: Mapping[tuple[int, int], PointChannel] | list[PointChannel],
    ) -> Flight:
        """A flight from per-point measurements; the flight-level stacks are built from them (points 1..P).

        Parameters
        ----------
        environment : int
        name : str
        planned_m : (P, K, 3) float, m, or None
        measurements : list of PointChannel, or mapping (point, channel) -> PointChannel
            Each channel must have points 1..P.
        """
        items = list(measurements.values()) if isinstance(measurements, Mapping) else list(measurements)
        meas = {(m.point, m.channel): m for m in items}
        if len(meas) != len(items):
            raise DatasetError(f"{name}: two measurements for the same (point, channel)")
        planned = None if planned_m is None else np.array(planned_m, dtype=np.float64)
        if planned is not None and (planned.ndim != 3 or planned.shape[2] != 3):
            raise DatasetError(f"{name}: planned_m has shape {planned.shape}; expected (P, K, 3)")
        stacks = {}
        for c in sorted({c for _, c in meas}):
            pts = sorted(p for p, cc in meas if cc == c)
            if pts != list(range(1, len(pts) + 1)):
                raise DatasetError(f"{name}: channel {c} has points {pts}; a flight needs points 1..P")
            if planned is not None and len(pts) != planned.shape[0]:
                raise DatasetError(
                    f"{name}: channel {c} has {len(pts)} points; the plan has {planned.shape[0]}"
                )
            stacks[c] = FlightStack.from_points(c, [meas[(p, c)] for p in pts])
        return cls(environment, name, planned, meas, stacks)

    @classmethod
    def from_si(
        cls,
        environment: int,
        name: str,
        planned_m: npt.ArrayLike,
        ranges_m: Mapping[int, npt.ArrayLike] | None = None,
        fixes_m: Mapping[int, npt.ArrayLike] | None = None,
    ) -> Flight:
        """Build a flight from metres (for synthetic datasets).

        Parameters
        ----------
        environment : int
        name : str
            Folder name, conventionally ``'Flying_<label>'``.
        planned_m : (P, K, 3) float, m
        ranges_m : mapping channel -> (P, K, M) float, m, optional
            NaN for no range. Every channel gets per-point files and flight-level stacks.
        fixes_m : mapping channel -> (P, K, 3) float, m, optional
            Fixes to store as ``Position_label`` (NaN when absent).
        """
        planned = np.array(planned_m, dtype=np.float64)
        if planned.ndim != 3 or planned.shape[2] != 3:
            raise DatasetError(f"{name}: planned_m has shape {planned.shape}; expected (P, K, 3)")
        p, k, _ = planned.shape
        meas: list[PointChannel] = []
        for c, r in sorted((ranges_m or {}).items()):
            rr = np.asarray(r, dtype=np.float64)
            if rr.shape != (p, k, ANCHOR_COUNT):
                raise DatasetError(f"{name}: channel {c} ranges_m has shape {rr.shape}; expected {(p, k, 8)}")
            ff = None if fixes_m is None or c not in fixes_m else np.asarray(fixes_m[c], dtype=np.float64)
            if ff is not None and ff.shape != (p, k, 3):
                raise DatasetError(f"{name}: channel {c} fixes_m has shape {ff.shape}; expected {(p, k, 3)}")
            meas += [PointChannel.from_si(i + 1, c, rr[i], None if ff is None else ff[i]) for i in range(p)]
        return cls.from_measurements(environment, name, planned, meas)


@dataclass(frozen=True, slots=True)
class Environment:
    """One ``Environment{e}``: its anchors and flights.

    Attributes
    ----------
    index : int
    anchors_cm : (3, M) uint16, cm
        ``Anchors.mat`` as stored (rows x, y, z; column k = anchor A(k)).
    flights : mapping name -> Flight
    """

    index: int
    anchors_cm: U16Array
    flights: Mapping[str, Flight] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _require_shape(f"Environment{self.index} anchors_cm", self.anchors_cm, (3, ANCHOR_COUNT), np.uint16)

    @property
    def site(self) -> Site | None:
        """Outdoor for Environment0, indoor for Environment1."""
        return Site.of_environment(self.index)

    @property
    def anchors(self) -> Anchors:
        """Anchors A1..A8 (ids 1..8), positions (8, 3) m."""
        return Anchors(
            np.arange(1, ANCHOR_COUNT + 1, dtype=np.int64), self.anchors_cm.T.astype(np.float64) / 100
        )

    @classmethod
    def from_si(
        cls, index: int, anchors_m: npt.ArrayLike, flights: Mapping[str, Flight] | None = None
    ) -> Environment:
        """Build from anchor positions (M, 3) in metres (rounded to whole cm, as Anchors.mat stores them)."""
        a = np.asarray(anchors_m, dtype=np.float64)
        if a.shape != (ANCHOR_COUNT, 3):
            raise DatasetError(
                f"Environment{index}: anchors_m has shape {a.shape}; expected ({ANCHOR_COUNT}, 3)"
            )
        if (a < 0).any() or (a > 655.35).any():
            raise DatasetError(
                f"Environment{index}: anchors must lie in 0..655.35 m (uint16 cm); got {a.tolist()}"
            )
        cm = np.ascontiguousarray(np.rint(a.T * _CM_PER_M).astype(np.uint16))
        return cls(index, cm, dict(flights or {}))
