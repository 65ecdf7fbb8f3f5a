"""The analysis of a whole Zhang-layout dataset (real or synthetic): static ranging tests, preprocessing,
every positioning method per flight, the CRLB and formation keeping.

:func:`analyze_campaign` is shared by ``uwbswarm validate`` (the real data, errors against the planned
points) and ``uwbswarm demo`` (the synthetic campaign, errors against the true positions, with measured
UAV-UAV ranges for the cooperative solver).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from uwbswarm.analysis.flights import FlightAnalysis, FlightInput, analyze_flight
from uwbswarm.analysis.formation_keeping import FormationSummary, formation_by_method
from uwbswarm.analysis.ranging_errors import RangingErrorAnalysis, analyze_static_tests
from uwbswarm.arrays import FloatArray
from uwbswarm.errors import DatasetError
from uwbswarm.estimate import DEFAULT_SIGMA_M
from uwbswarm.io import Flight, ZhangDataset
from uwbswarm.ranging.preprocess import PreprocessResult, channel_biases, preprocess_channels

__all__ = [
    "PREPROCESSED_METHODS",
    "CampaignAnalysis",
    "FlightPreprocessing",
    "analyze_campaign",
    "flight_input",
    "preprocessing_frame",
]

#: Methods re-run on the preprocessed ranges to show what preprocessing buys.
PREPROCESSED_METHODS: tuple[str, ...] = ("anchor-ref", "gn", "robust", "smoother")

_ENV_NAMES = {0: "Environment0 (outdoor)", 1: "Environment1 (indoor)"}
_SITE_OF_ENV = {0: "outdoor", 1: "indoor"}


@dataclass(frozen=True, slots=True)
class FlightPreprocessing:
    """Preprocessing of one flight: per channel what was flagged, and the methods re-run on the result.

    Attributes
    ----------
    flight : str
    channels : tuple of int
    results : tuple of PreprocessResult
        One per channel.
    analysis : FlightAnalysis
        :data:`PREPROCESSED_METHODS` on the preprocessed ranges.
    """

    flight: str
    channels: tuple[int, ...]
    results: tuple[PreprocessResult, ...]
    analysis: FlightAnalysis


@dataclass(frozen=True, slots=True)
class CampaignAnalysis:
    """Everything :func:`analyze_campaign` computed.

    Attributes
    ----------
    source : str
        What the data is (for captions).
    ranging : RangingErrorAnalysis or None
        None when the dataset holds no static tests.
    flights : tuple of FlightAnalysis
        Flights with measurements, in dataset order.
    preprocessing : tuple of FlightPreprocessing
    biases : dict
        ``biases[environment index][channel]`` (m) used for compensation (empty without static tests).
    planned_only : tuple of str
        Flights whose planned trajectory exists but whose measurements are not in the dataset.
    formation : tuple of list of FormationSummary
        Per flight (same order as ``flights``): the plan, the true positions held (simulation) and every
        method's fixes against the planned formation.
    """

    source: str
    ranging: RangingErrorAnalysis | None
    flights: tuple[FlightAnalysis, ...]
    preprocessing: tuple[FlightPreprocessing, ...]
    biases: dict[int, dict[int, float]]
    planned_only: tuple[str, ...]
    formation: tuple[list[FormationSummary], ...] = ()


def flight_input(
    ds: ZhangDataset,
    flight: Flight,
    truth_m: FloatArray | None = None,
    inter_m: FloatArray | None = None,
    sigma_m: float = DEFAULT_SIGMA_M,
) -> FlightInput:
    """A :class:`FlightInput` from a dataset flight.

    Parameters
    ----------
    ds : ZhangDataset
    flight : Flight
    truth_m : (P, K, 3) or (P, C, K, 3) float, m, optional
        True positions (simulation; per channel when the UAVs moved between the channels' captures); default
        the planned points (``Flying_path``), as the authors use.
    inter_m : (P, C, K, K) float, m, optional
        Measured UAV-UAV ranges (simulation).
    sigma_m : float, m
    """
    chans = flight.channels
    pts = flight.points
    if not pts:
        raise DatasetError(f"{flight.name}: no measurements in the dataset")
    ranges = np.stack([flight.ranges_m(c) for c in chans], axis=1)  # (P, C, K, M)
    fixes = np.stack([flight.fixes_m(c) for c in chans], axis=1)
    idx = np.asarray(pts, dtype=np.int64) - 1
    if truth_m is not None:
        t = np.asarray(truth_m, dtype=np.float64)[idx]
        reference, kind = (t if t.ndim == 4 else t[:, None]), "true positions"
    elif flight.planned_m is not None:
        reference, kind = flight.planned_m[idx][:, None], "planned points (Flying_path)"
    else:
        raise DatasetError(f"{flight.name}: no planned trajectory and no truth to take errors against")
    reference = np.ascontiguousarray(np.broadcast_to(reference, (*ranges.shape[:3], 3)))
    stored = None if np.isnan(fixes).all() else fixes
    return FlightInput(
        environment=_ENV_NAMES.get(flight.environment, f"Environment{flight.environment}"),
        name=flight.name,
        anchors=ds.environment_of(flight).anchors.positions,
        channels=chans,
        ranges=ranges,
        reference=reference,
        reference_kind=kind,
        times=np.asarray(pts, dtype=np.float64),
        authors_fixes=stored,
        inter_ranges=None if inter_m is None else np.asarray(inter_m, dtype=np.float64),
        sigma_m=sigma_m,
        planned=None if flight.planned_m is None else flight.planned_m[idx],
    )


def _biases(ranging: RangingErrorAnalysis | None) -> dict[int, dict[int, float]]:
    if ranging is None:
        return {}
    out: dict[int, dict[int, float]] = {}
    s = ranging.samples
    for env, site in _SITE_OF_ENV.items():
        sub = s[s["environment"].str.startswith(site)]
        if not sub.empty and (sub["condition"] == "LOS").any():
            out[env] = channel_biases(sub)
    return out


def analyze_campaign(
    ds: ZhangDataset,
    *,
    source: str,
    truth: Mapping[str, FloatArray] | None = None,
    inter: Mapping[str, FloatArray] | None = None,
    sigma_m: float = DEFAULT_SIGMA_M,
    methods: Sequence[str] | None = None,
    preprocessed_methods: Sequence[str] = PREPROCESSED_METHODS,
    progress: Callable[[Sequence[Flight], str], Iterable[Flight]] | None = None,
) -> CampaignAnalysis:
    """Analyse a dataset (see the module docstring).

    Parameters
    ----------
    ds : ZhangDataset
    source : str
        Description of the data for captions (e.g. "shared copy of the Zhang et al. 2025 dataset").
    truth : mapping flight name -> (P, K, 3) or (P, C, K, 3), optional
        True positions (simulation); flights without one use their planned points.
    inter : mapping flight name -> (P, C, K, K), optional
        Measured UAV-UAV ranges (simulation).
    sigma_m : float, m
        Range sigma for the weighted methods and the CRLB.
    methods : sequence of str, optional
        Keys of :data:`uwbswarm.analysis.flights.METHODS` (default all).
    preprocessed_methods : sequence of str
        Methods re-run on the preprocessed ranges (those of ``methods`` among them).
    progress : callable, optional
        ``progress(flights, desc)`` wraps the loop over flights (e.g. in a progress bar) and yields them.
    """
    ranging = analyze_static_tests(ds.static) if ds.static else None
    biases = _biases(ranging)
    measured = [f for f in ds.flights if f.measurements]
    planned_only = tuple(f.name for f in ds.flights if not f.measurements)
    wrap = progress or (lambda items, _desc: items)
    analyses: list[FlightAnalysis] = []
    pre: list[FlightPreprocessing] = []
    for f in wrap(measured, "flights"):
        fi = flight_input(
            ds,
            f,
            None if truth is None else truth.get(f.name),
            None if inter is None else inter.get(f.name),
            sigma_m,
        )
        analyses.append(analyze_flight(fi, methods))
        results = preprocess_channels(fi.ranges, fi.channels, biases.get(f.environment))
        rp = np.stack([r.ranges for r in results], axis=1)
        keep = [m for m in preprocessed_methods if methods is None or m in methods]
        pre.append(
            FlightPreprocessing(f.name, fi.channels, tuple(results), analyze_flight(fi.with_ranges(rp), keep))
        )
    formation = tuple(formation_by_method(fa) for fa in analyses)
    return CampaignAnalysis(source, ranging, tuple(analyses), tuple(pre), biases, planned_only, formation)


def preprocessing_frame(pre: Sequence[FlightPreprocessing]) -> pd.DataFrame:
    """One row per flight and channel: ranges, stale, jumps, abnormal share and the bias subtracted."""
    rows = []
    for fp in pre:
        for c, r in zip(fp.channels, fp.results, strict=True):
            rows.append(
                {
                    "flight": fp.flight,
                    "channel": c,
                    "ranges": r.n_ranges,
                    "stale": r.n_stale,
                    "jumps": r.n_jump,
                    "abnormal_pct": 100.0 * r.n_abnormal / max(r.n_ranges, 1),
                    "bias_m": r.bias_m,
                }
            )
    return pd.DataFrame(rows)
