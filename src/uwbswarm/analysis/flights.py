"""Positioning error analysis of Zhang-style flights: every method, every metric, the CRLB.

A :class:`FlightInput` holds one flight in SI units, whatever it came from (the real dataset read by
:mod:`uwbswarm.io.zhang`, or the synthetic campaign of :mod:`uwbswarm.sim`): anchors (M, 3), ranges
(P, C, K, M) for P trajectory points, C channels and K UAVs, and the reference positions (P, K, 3) errors are
taken against (the true positions in simulation, the planned points on real data, as the authors do).

:func:`analyze_flight` runs the methods of :data:`METHODS` on it. The per-fix methods give one fix per point,
channel and UAV (P * C * K samples, 840 for a Zhang flight, as in the authors' Fig. 11); the trackers run
along the trajectory per channel and UAV, so they give the same number of samples; the cooperative solver
adds the measured UAV-UAV ranges when the flight has them (the real dataset has none: its UAV-UAV matrices
are computed from the authors' fixes, so they are never used as measurements here).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from uwbswarm.analysis.metrics import PositionMetrics, error_authors, evaluate_positions
from uwbswarm.arrays import FloatArray
from uwbswarm.errors import ConfigError, GeometryError
from uwbswarm.estimate import DEFAULT_SIGMA_M
from uwbswarm.geometry import crlb

__all__ = [
    "METHODS",
    "FlightAnalysis",
    "FlightInput",
    "MethodResult",
    "MethodSpec",
    "analyze_flight",
    "planned_acceleration_q",
    "residual_sigma",
]


@dataclass(frozen=True, slots=True)
class FlightInput:
    """One flight in SI units.

    Attributes
    ----------
    environment : str
        e.g. ``"Environment0 (outdoor)"``.
    name : str
        e.g. ``"Flying_straight"``.
    anchors : (M, 3) float64, m
    channels : tuple of int
        The C channels of the second axis of ``ranges``.
    ranges : (P, C, K, M) float64, m
        Anchor-UAV ranges, NaN where missing.
    reference : (P, C, K, 3) float64, m
        Positions the errors are taken against, per point, channel and UAV.
    reference_kind : str
        What ``reference`` is ("true positions" or "planned points").
    times : (P,) float64, s
        Epoch times for the trackers (the trajectory point index when the data has no clock).
    authors_fixes : (P, C, K, 3) float64, m, optional
        The fixes stored in the dataset (``Position_label``).
    inter_ranges : (P, C, K, K) float64, m, optional
        Measured UAV-UAV ranges (simulation only).
    sigma_m : float, m
        Range noise standard deviation assumed by the weighted methods and the CRLB.
    planned : (P, K, 3) float64, m, optional
        The planned trajectory (the trackers take their process noise from its accelerations).
    """

    environment: str
    name: str
    anchors: FloatArray
    channels: tuple[int, ...]
    ranges: FloatArray
    reference: FloatArray
    reference_kind: str
    times: FloatArray
    authors_fixes: FloatArray | None = None
    inter_ranges: FloatArray | None = None
    sigma_m: float = DEFAULT_SIGMA_M
    planned: FloatArray | None = None

    def __post_init__(self) -> None:
        if self.ranges.ndim != 4 or self.ranges.shape[3] != self.anchors.shape[0]:
            raise GeometryError(
                f"{self.name}: ranges have shape {self.ranges.shape}; "
                f"expected (P, C, K, {self.anchors.shape[0]})"
            )
        p, c, k, _ = self.ranges.shape
        if self.reference.shape != (p, c, k, 3):
            raise GeometryError(
                f"{self.name}: reference has shape {self.reference.shape}; expected {(p, c, k, 3)}"
            )
        if len(self.channels) != c:
            raise GeometryError(
                f"{self.name}: {len(self.channels)} channel numbers for {c} channels of ranges"
            )
        if self.times.shape != (p,):
            raise GeometryError(f"{self.name}: times have shape {self.times.shape}; expected ({p},)")

    @property
    def label(self) -> str:
        """Short flight name (``straight`` for ``Flying_straight``)."""
        return self.name.removeprefix("Flying_")

    @property
    def shape(self) -> tuple[int, int, int]:
        """(P, C, K)."""
        p, c, k, _ = self.ranges.shape
        return p, c, k

    def with_ranges(self, ranges: FloatArray) -> FlightInput:
        """A copy with other ranges (e.g. preprocessed), same shape."""
        if ranges.shape != self.ranges.shape:
            raise GeometryError(f"{self.name}: new ranges {ranges.shape}; expected {self.ranges.shape}")
        return FlightInput(
            self.environment,
            self.name,
            self.anchors,
            self.channels,
            ranges,
            self.reference,
            self.reference_kind,
            self.times,
            self.authors_fixes,
            self.inter_ranges,
            self.sigma_m,
            self.planned,
        )


@dataclass(frozen=True, slots=True)
class MethodSpec:
    """A positioning method of the analysis.

    Attributes
    ----------
    key : str
        Short identifier (``"anchor-ref"``, ``"gn"``, ``"ekf"``...).
    label : str
        Name shown in tables and legends.
    description : str
        One sentence for the report captions.
    run : callable
        ``run(flight, cache) -> (P, C, K, 3)`` fixes in m, NaN where none; or None when not applicable.
        ``cache`` is a dict shared by the methods of one :func:`analyze_flight` call (e.g. the robust fixes
        that the cooperative solver starts from, the filter run the smoother reuses).
    """

    key: str
    label: str
    description: str
    run: Callable[[FlightInput, dict[str, Any]], FloatArray | None]


def _per_fix(method: str) -> Callable[[FlightInput, dict[str, Any]], FloatArray | None]:
    def run(flight: FlightInput, cache: dict[str, Any]) -> FloatArray:
        from uwbswarm.solvers import solve

        return solve(flight.anchors, flight.ranges, method=method, sigma=flight.sigma_m).positions

    return run


def _robust(flight: FlightInput, cache: dict[str, Any]) -> Any:
    if "robust" not in cache:
        from uwbswarm.solvers import solve

        cache["robust"] = solve(flight.anchors, flight.ranges, method="auto", sigma=flight.sigma_m)
    return cache["robust"]


def _robust_fixes(flight: FlightInput, cache: dict[str, Any]) -> FloatArray:
    return np.asarray(_robust(flight, cache).positions, dtype=np.float64)


def residual_sigma(flight: FlightInput, cache: dict[str, Any] | None = None) -> FloatArray:
    """Range noise per channel from the data: the RMS range residual against the robust per-epoch fixes.

    The fixes' covariances assume the solver's sigma; a tracker on those fixes needs them scaled to the
    second moment of the range error. The residual of every range (the excluded ones included) against the
    robust fix of its epoch estimates it from each flight's own data, without looking at the truth;
    heavy-tailed flight data (the real dataset's range errors have a MAD of about 0.15 m but an RMS above
    1 m) then gets a filter that does not lock onto its first outliers. ``flight.sigma_m`` is the floor.

    Returns
    -------
    (C,) float64, m
    """
    fixes = _robust_fixes(flight, cache if cache is not None else {})
    d = np.linalg.norm(fixes[..., None, :] - flight.anchors, axis=-1)  # (P, C, K, M)
    e = flight.ranges - d
    out = np.empty(e.shape[1])
    for j in range(e.shape[1]):
        v = e[:, j][np.isfinite(e[:, j])]
        out[j] = float(np.sqrt(np.mean(v * v))) if v.size else flight.sigma_m
    return np.maximum(out, flight.sigma_m)


def planned_acceleration_q(flight: FlightInput) -> float:
    """Acceleration PSD of the trackers' constant-velocity model from the planned trajectory.

    The plan is known in advance (it is the authors' truth, not a measurement): its second differences
    give the typical acceleration a per epoch step; q = mean |a|^2 / 3 per axis (units of m^2 per step^3 when
    the epochs are trajectory points one step apart). Floored at 1e-3 so that a straight flight keeps a
    little process noise.
    """
    plan = flight.planned if flight.planned is not None else flight.reference.mean(axis=1)
    if plan.shape[0] < 3:
        return 1.0
    acc = np.diff(plan, n=2, axis=0)  # (P - 2, K, 3)
    return max(float(np.nanmean(acc * acc)), 1e-3)


def _cooperative(flight: FlightInput, cache: dict[str, Any]) -> FloatArray | None:
    """Joint solve per point and channel with the measured UAV-UAV ranges, started from the robust fixes."""
    if flight.inter_ranges is None:
        return None
    from uwbswarm.coop import solve_cluster

    start = _robust_fixes(flight, cache)
    p, c, k = flight.shape
    out = np.full((p, c, k, 3), np.nan)
    for i in range(p):
        for j in range(c):
            fix = solve_cluster(
                flight.anchors,
                flight.ranges[i, j],
                flight.inter_ranges[i, j],
                x0=start[i, j],
                sigma=flight.sigma_m,
                loss="huber",
                covariance="none",
                # Started at the robust fixes, a few LM steps converge; stop at a 1 um step (far below noise).
                max_iter=10,
                tol=1e-6,
            )
            out[i, j] = fix.positions
    return out


def _tracked(smooth: bool) -> Callable[[FlightInput, dict[str, Any]], FloatArray | None]:
    def run(flight: FlightInput, cache: dict[str, Any]) -> FloatArray:
        from uwbswarm.tracking.fixes import track_fixes

        key = "smoother" if smooth else "ekf"
        if key not in cache:
            fixes = _robust(flight, cache)
            # The fixes' covariances assume flight.sigma_m; the data's own range residual rescales them.
            scale = (residual_sigma(flight, cache) / flight.sigma_m) ** 2
            q = planned_acceleration_q(flight)
            filt, smoothed = np.full((2, *flight.shape, 3), np.nan)
            for j in range(flight.shape[1]):
                track = track_fixes(
                    fixes.positions[:, j], fixes.covariance[:, j], flight.times, q=q, scale=float(scale[j])
                )
                filt[:, j], smoothed[:, j] = track.filtered, track.positions
            cache["ekf"], cache["smoother"] = filt, smoothed
        return np.asarray(cache[key], dtype=np.float64)

    return run


def _whole_flight(flight: FlightInput, cache: dict[str, Any]) -> FloatArray:
    """The tracking package's real-data pipeline: one robust smoothing problem over the whole flight, all
    channels fused, range offsets self-calibrated (and measured UAV-UAV ranges when there are any)."""
    import warnings

    from uwbswarm.tracking.flight import track_flight

    inter = None
    if flight.inter_ranges is not None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN pairs stay NaN
            inter = np.nanmedian(flight.inter_ranges, axis=1)  # (P, K, K): one range per pair and point
    track = track_flight(
        flight.anchors, np.transpose(flight.ranges, (0, 2, 1, 3)), flight.times, inter, covariance=False
    )
    # One fused position per point and UAV, scored against each channel's reference.
    return np.ascontiguousarray(np.broadcast_to(track.positions[:, None], flight.reference.shape))


#: The methods of the analysis, in table order.
METHODS: tuple[MethodSpec, ...] = (
    MethodSpec(
        "anchor-ref",
        "authors' LS",
        "the Zhang authors' linear least squares, every equation differenced against anchor A1",
        _per_fix("anchor-ref"),
    ),
    MethodSpec(
        "wls", "WLS", "weighted linearised least squares with 1/d weights (Zhang Eqs. 8-9)", _per_fix("wls")
    ),
    MethodSpec("closed-form", "closed form", "constrained two-step WLS closed form", _per_fix("closed-form")),
    MethodSpec(
        "gn", "Gauss-Newton", "ML Levenberg-Marquardt on the ranges from the closed form", _per_fix("gn")
    ),
    MethodSpec(
        "robust",
        "robust",
        "the solvers' default: Gauss-Newton with chi-square fault detection and exclusion",
        _robust_fixes,
    ),
    MethodSpec(
        "coop",
        "cooperative",
        "joint cluster solve per point and channel with measured UAV-UAV ranges (Huber loss)",
        _cooperative,
    ),
    MethodSpec(
        "ekf",
        "Kalman filter",
        "constant-velocity Kalman filter along the trajectory per channel on the robust fixes (gated)",
        _tracked(False),
    ),
    MethodSpec(
        "smoother",
        "RTS smoother",
        "the same Kalman filter followed by a Rauch-Tung-Striebel smoother",
        _tracked(True),
    ),
    MethodSpec(
        "flight",
        "whole-flight smoother",
        "uwbswarm.tracking.track_flight: robust (Cauchy, self-scaled) batch smoothing of the whole flight "
        "with "
        "the 4 channels fused, stale ranges dropped, per-device range offsets calibrated, CV motion prior",
        _whole_flight,
    ),
)


@dataclass(frozen=True, slots=True)
class MethodResult:
    """One method on one flight.

    Attributes
    ----------
    spec : MethodSpec
    fixes : (P, C, K, 3) float64, m
    errors_authors : (P, C, K) float64, m
        sqrt(|e|^2 / 3) per fix.
    metrics : PositionMetrics
    seconds : float
        Wall time of the method on the flight.
    """

    spec: MethodSpec
    fixes: FloatArray
    errors_authors: FloatArray
    metrics: PositionMetrics
    seconds: float


@dataclass(frozen=True, slots=True)
class FlightAnalysis:
    """Every method on one flight, with the CRLB of the reference points.

    Attributes
    ----------
    flight : FlightInput
    results : tuple of MethodResult
        In :data:`METHODS` order; methods that do not apply (e.g. cooperative without UAV-UAV ranges) are
        absent and listed in ``skipped``.
    crlb_rmse : (P, C, K) float64, m
        Per-axis RMSE bound sqrt(tr(CRLB)/3) at the reference points with ``flight.sigma_m``.
    skipped : tuple of str
        ``"method: reason"`` lines.
    authors_stored : MethodResult or None
        The dataset's stored fixes scored like a method (None when the input has none).
    """

    flight: FlightInput
    results: tuple[MethodResult, ...]
    crlb_rmse: FloatArray
    skipped: tuple[str, ...] = field(default_factory=tuple)
    authors_stored: MethodResult | None = None

    def result(self, key: str) -> MethodResult:
        """The result of one method by key."""
        for r in self.results:
            if r.spec.key == key:
                return r
        raise ConfigError(
            f"{self.flight.name}: no result for {key!r}; have {[r.spec.key for r in self.results]}"
        )


def _score(spec: MethodSpec, fixes: FloatArray, flight: FlightInput, seconds: float) -> MethodResult:
    ref = flight.reference
    return MethodResult(spec, fixes, error_authors(fixes, ref), evaluate_positions(fixes, ref), seconds)


def analyze_flight(flight: FlightInput, methods: Sequence[str] | None = None) -> FlightAnalysis:
    """Run ``methods`` (keys of :data:`METHODS`, default all) on ``flight`` and score them.

    Raises
    ------
    ConfigError
        An unknown method key.
    """
    known = {m.key: m for m in METHODS}
    keys = list(methods) if methods is not None else list(known)
    bad = [k for k in keys if k not in known]
    if bad:
        raise ConfigError(f"unknown analysis method(s) {bad}; expected some of {list(known)}")
    results: list[MethodResult] = []
    skipped: list[str] = []
    cache: dict[str, Any] = {}
    for key in keys:
        spec = known[key]
        t0 = time.perf_counter()
        fixes = spec.run(flight, cache)
        dt = time.perf_counter() - t0
        if fixes is None:
            skipped.append(f"{spec.label}: no measured UAV-UAV ranges in this data")
            continue
        results.append(_score(spec, np.asarray(fixes, dtype=np.float64), flight, dt))
    stored = None
    if flight.authors_fixes is not None:
        spec = MethodSpec("stored", "stored fixes", "the dataset's Position_label fixes", lambda _f, _c: None)
        stored = _score(spec, flight.authors_fixes, flight, 0.0)
    bound = crlb(flight.anchors, flight.reference, sigma=flight.sigma_m).rmse_bound
    return FlightAnalysis(flight, tuple(results), np.asarray(bound, dtype=np.float64), tuple(skipped), stored)
