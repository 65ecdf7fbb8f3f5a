"""Formation keeping per flight and method, from :func:`uwbswarm.coop.formation.formation_report`.

For every method's fixes (and, in simulation, the true positions the UAVs actually held), each channel's
sequence of trajectory points is compared with the planned formation: inter-UAV distance errors, the shape
error left after the best rigid alignment, the centroid error, the smallest separation and near-collision
events, and the share of points within the shape tolerance. The channels are pooled.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from uwbswarm.analysis.flights import FlightAnalysis
from uwbswarm.analysis.report import Table
from uwbswarm.arrays import FloatArray
from uwbswarm.errors import DatasetError

if TYPE_CHECKING:  # imported where used, so that ``uwbswarm evaluate --help`` (its defaults) starts at once
    import pandas as pd

    from uwbswarm.coop.formation import FormationReport
    from uwbswarm.io.tables import TruthTable

__all__ = [
    "DEFAULT_MIN_SEPARATION_M",
    "DEFAULT_TOLERANCE_M",
    "FormationSummary",
    "formation_by_method",
    "formation_from_tables",
    "formation_table",
]

# The planned Zhang formations put each UAV a median 0.96 m (outdoor) and 1.9-2.1 m (indoor) from its nearest
# neighbour; both thresholds are half the outdoor spacing.
#: Shape error counted as holding the formation (m).
DEFAULT_TOLERANCE_M = 0.5
#: Pairs closer than this are near-collision events (m).
DEFAULT_MIN_SEPARATION_M = 0.5
#: Columns that split a fixes table into separate formations (as in :mod:`uwbswarm.analysis.evaluate`).
_GROUP_COLUMNS = ("flight", "method", "channel")


@dataclass(frozen=True, slots=True)
class FormationSummary:
    """Formation keeping of one set of positions over a flight (channels pooled).

    Attributes
    ----------
    label : str
    reports : tuple of FormationReport
        One per channel.
    distance_rmse_m, shape_error_m, centroid_error_m : float, m
        Means over points and channels.
    min_separation_m : float, m
        Smallest separation seen.
    near_collisions : int
    within_tolerance : float
        Share (0..1) of points within the shape tolerance.
    shape_per_point : (P,) float64, m
        Shape error per point, averaged over the channels.
    """

    label: str
    reports: tuple[FormationReport, ...]
    distance_rmse_m: float
    shape_error_m: float
    centroid_error_m: float
    min_separation_m: float
    near_collisions: int
    within_tolerance: float
    shape_per_point: FloatArray


def _summarise(label: str, planned: FloatArray, positions: FloatArray, times: FloatArray) -> FormationSummary:
    from uwbswarm.coop.formation import formation_report

    reps = tuple(
        formation_report(
            planned,
            positions[:, j],
            times,
            tolerance=DEFAULT_TOLERANCE_M,
            min_separation=DEFAULT_MIN_SEPARATION_M,
        )
        for j in range(positions.shape[1])
    )
    shape = np.stack([r.shape_error for r in reps], axis=1)  # (P, C)
    return FormationSummary(
        label=label,
        reports=reps,
        distance_rmse_m=float(np.nanmean([r.distance_rmse for r in reps])),
        shape_error_m=float(np.nanmean(shape)),
        centroid_error_m=float(np.nanmean([np.linalg.norm(r.centroid_error, axis=1) for r in reps])),
        min_separation_m=float(np.nanmin([r.min_separation for r in reps])),
        near_collisions=int(sum(len(r.collisions) for r in reps)),
        within_tolerance=float(np.mean([r.time_within_tolerance for r in reps])),
        shape_per_point=np.asarray(np.nanmean(shape, axis=1), dtype=np.float64),
    )


def formation_by_method(fa: FlightAnalysis) -> list[FormationSummary]:
    """Formation keeping of the true positions held (simulation only) and of every method's fixes."""
    flight = fa.flight
    planned = flight.planned if flight.planned is not None else flight.reference[:, 0]
    out = [
        _summarise(
            "planned formation",
            planned,
            np.broadcast_to(planned[:, None], flight.reference.shape),
            flight.times,
        )
    ]
    if flight.reference_kind == "true positions":
        out.append(_summarise("true positions held", planned, flight.reference, flight.times))
    for r in fa.results:
        out.append(_summarise(r.spec.label, planned, r.fixes, flight.times))
    return out


def formation_table(fa: FlightAnalysis, summaries: list[FormationSummary]) -> Table:
    """The formation-keeping table of one flight."""
    return Table(
        (
            "positions",
            "distance RMSE (m)",
            "shape error (m)",
            "centroid error (m)",
            "min separation (m)",
            f"pairs < {DEFAULT_MIN_SEPARATION_M:g} m",
            f"shape within {DEFAULT_TOLERANCE_M:g} m (%)",
        ),
        tuple(
            (
                s.label,
                s.distance_rmse_m,
                s.shape_error_m,
                s.centroid_error_m,
                s.min_separation_m,
                s.near_collisions,
                100.0 * s.within_tolerance,
            )
            for s in summaries
        ),
        title=f"{fa.flight.label}: formation keeping against the plan (channels pooled)",
    )


def formation_from_tables(
    fixes: pd.DataFrame,
    truth: TruthTable,
    group_by: Sequence[str] | None = None,
    *,
    tolerance: float = DEFAULT_TOLERANCE_M,
    min_separation: float = DEFAULT_MIN_SEPARATION_M,
    source: str = "fixes",
) -> Table:
    """Formation keeping of a fixes table against a planned (truth) table, one row per group.

    Parameters
    ----------
    fixes : DataFrame
        Time column, ``tag_id``, ``x``, ``y``, ``z`` (m) and optional group columns.
    truth : TruthTable
        The planned formation (same time column kind); tags missing at an epoch are left out there.
    group_by : sequence of str, optional
        Default: those of ``flight``, ``method``, ``channel`` present in ``fixes``.
    tolerance, min_separation : float, m
        Shape tolerance and near-collision threshold of :func:`uwbswarm.coop.formation.formation_report`.
    """
    from uwbswarm.coop.formation import formation_report
    from uwbswarm.io.tables import TruthTable, time_column

    tcol = time_column(fixes, source)
    groups = list(group_by) if group_by is not None else [c for c in _GROUP_COLUMNS if c in fixes.columns]
    bad = [g for g in groups if g not in fixes.columns]
    if bad:
        raise DatasetError(f"{source}: group column(s) {bad} not in {list(fixes.columns)}")
    rows = []
    parts = fixes.groupby(groups, sort=True) if groups else [((), fixes)]
    for key, part in parts:
        times = np.sort(part[tcol].unique())
        tags = np.sort(part["tag_id"].unique()).astype(np.int64)
        est = TruthTable.from_frame(part[[tcol, "tag_id", "x", "y", "z"]], source).to_array(times, tags)
        plan = truth.to_array(times, tags)
        rep = formation_report(
            plan, est, np.asarray(times, dtype=np.float64), tolerance=tolerance, min_separation=min_separation
        )
        label = (
            ", ".join(
                f"{g}={v}" for g, v in zip(groups, key if isinstance(key, tuple) else (key,), strict=True)
            )
            or "all"
        )
        rows.append(
            (
                label,
                len(times),
                float(np.nanmean(rep.distance_rmse)),
                float(np.nanmean(rep.shape_error)),
                float(np.nanmean(np.linalg.norm(rep.centroid_error, axis=1))),
                float(np.nanmin(rep.min_separation)),
                len(rep.collisions),
                100.0 * rep.time_within_tolerance,
            )
        )
    return Table(
        (
            "group",
            "epochs",
            "distance RMSE (m)",
            "shape error (m)",
            "centroid error (m)",
            "min separation (m)",
            f"pairs < {min_separation:g} m",
            f"shape within {tolerance:g} m (%)",
        ),
        tuple(rows),
        title=f"Formation keeping of {source} against the planned formation",
    )
