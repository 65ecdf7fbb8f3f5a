"""Flight analysis on small hand-made flights: exact ranges give exact fixes, bad inputs are refused."""

from __future__ import annotations

import numpy as np
import pytest

from uwbswarm.analysis.flights import FlightInput, analyze_flight, planned_acceleration_q
from uwbswarm.analysis.formation_keeping import formation_by_method
from uwbswarm.errors import ConfigError, GeometryError

ATOL_M = 1e-6
#: uwbswarm.solvers' closed form leaves ~0.2 mm on noise-free ranges at the time of writing (reported to the
#: solvers owner); the analysis only has to pass its fixes through.
CLOSED_FORM_ATOL_M = 1e-3
ANCHORS = np.array(
    [[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0], [0, 0, 7.9], [18, 0, 7.9], [18, 12, 7.9], [0, 12, 7.9]],
    dtype=np.float64,
)


def _flight(noise_m: float = 0.0, seed: int = 0) -> FlightInput:
    rng = np.random.default_rng(seed)
    p, c, k = 6, 2, 3
    base = np.array([[4.0, 4.0, 3.0], [6.0, 5.0, 3.5], [8.0, 4.0, 3.0]])
    plan = base[None] + np.arange(p)[:, None, None] * np.array([0.5, 0.0, 0.1])  # (P, K, 3)
    ref = np.broadcast_to(plan[:, None], (p, c, k, 3)).copy()
    ranges = np.linalg.norm(ref[..., None, :] - ANCHORS, axis=-1) + noise_m * rng.standard_normal(
        (p, c, k, 8)
    )
    return FlightInput(
        environment="test",
        name="Flying_test",
        anchors=ANCHORS,
        channels=(2, 3),
        ranges=ranges,
        reference=ref,
        reference_kind="planned points (Flying_path)",
        times=np.arange(1.0, p + 1),
        planned=plan,
    )


def test_exact_ranges_give_exact_fixes_for_per_epoch_methods() -> None:
    fa = analyze_flight(_flight(), ["anchor-ref", "wls", "closed-form", "gn", "robust"])
    for r in fa.results:
        tol = CLOSED_FORM_ATOL_M if r.spec.key == "closed-form" else ATOL_M
        assert r.metrics.e3d.max < tol, r.spec.key
        assert r.fixes.shape == (6, 2, 3, 3)
    assert fa.crlb_rmse.shape == (6, 2, 3) and np.all(fa.crlb_rmse > 0)


def test_cooperative_is_skipped_without_inter_ranges() -> None:
    fa = analyze_flight(_flight(0.05), ["coop", "gn"])
    assert [r.spec.key for r in fa.results] == ["gn"]
    assert fa.skipped and "UAV-UAV" in fa.skipped[0]


def test_formation_of_exact_fixes_is_the_plan() -> None:
    fa = analyze_flight(_flight(), ["gn"])
    planned, gn = formation_by_method(fa)
    assert planned.label == "planned formation" and planned.shape_error_m == 0.0
    assert gn.shape_error_m < ATOL_M and gn.within_tolerance == 1.0


def test_process_noise_from_plan() -> None:
    # The plan moves at constant velocity: no acceleration, so q sits at its floor.
    assert planned_acceleration_q(_flight()) == pytest.approx(1e-3)


def test_unknown_method_and_bad_shapes() -> None:
    with pytest.raises(ConfigError, match="unknown analysis method"):
        analyze_flight(_flight(), ["magic"])
    f = _flight()
    with pytest.raises(GeometryError, match="reference has shape"):
        FlightInput("t", "x", ANCHORS, (2, 3), f.ranges, f.reference[:, 0], "p", f.times)
    with pytest.raises(GeometryError, match="channel numbers"):
        FlightInput("t", "x", ANCHORS, (2,), f.ranges, f.reference, "p", f.times)
    with pytest.raises(GeometryError, match="new ranges"):
        f.with_ranges(f.ranges[:, :1])
