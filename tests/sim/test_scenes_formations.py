"""Zhang scenes and planned flights, parametric formations, TIERS layouts and TDMA."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uwbswarm.errors import ConfigError
from uwbswarm.sim import (
    TIERS_SEPARATIONS_M,
    FormationShape,
    TiersFlight,
    ZhangFlight,
    circle_flight,
    climb_flight,
    disperse_flight,
    formation_offsets,
    planned_flight,
    sample_path,
    straight_flight,
    tag_offsets,
    tdma_schedule,
    tiers_scene,
    zhang_scene,
)

ATOL_M = 1e-9


def test_zhang_anchor_boxes() -> None:
    out = zhang_scene("outdoor")
    np.testing.assert_allclose(out.size_m, [18.0, 12.0, 7.9])
    np.testing.assert_allclose(out.anchors[0], 0.0)
    assert zhang_scene(1).size_m.tolist() == pytest.approx([18.8, 15.0, 6.6])
    assert list(out.anchor_ids) == list(range(1, 9))
    with pytest.raises(ConfigError, match="indoor"):
        zhang_scene("attic")


@pytest.mark.parametrize(
    ("flight", "zmin", "zmax"),
    [("straight", 4.75, 4.95), ("climb", 2.13, 7.92), ("circle", 0.48, 4.83), ("disperse", 0.47, 4.86)],
)
def test_embedded_plans_match_dataset_notes(flight: str, zmin: float, zmax: float) -> None:
    plan = planned_flight(flight)
    assert plan.shape == (30, 7, 3)
    assert plan[..., 2].min() == pytest.approx(zmin, abs=0.01)
    assert plan[..., 2].max() == pytest.approx(zmax, abs=0.01)
    assert ZhangFlight.parse(f"Flying_{flight}").environment.value in ("outdoor", "indoor")


def test_embedded_plans_equal_shared_flying_path(zhang_root: Path) -> None:
    from uwbswarm.io import read_dataset

    ds = read_dataset(zhang_root, static=False)
    for f in ZhangFlight:
        np.testing.assert_allclose(planned_flight(f), ds.flight(f.value).planned_m, atol=ATOL_M)
    np.testing.assert_allclose(
        planned_flight("circle", root=zhang_root), planned_flight("circle"), atol=ATOL_M
    )


def test_unknown_flight_lists_valid() -> None:
    with pytest.raises(ConfigError, match="straight"):
        ZhangFlight.parse("loop")


@pytest.mark.parametrize("shape", list(FormationShape))
@pytest.mark.parametrize("k", [1, 2, 7, 12])
def test_formation_offsets_centred_and_spaced(shape: FormationShape, k: int) -> None:
    off = formation_offsets(shape, k, spacing_m=2.0)
    assert off.shape == (k, 3)
    np.testing.assert_allclose(off.mean(axis=0), 0.0, atol=ATOL_M)
    if k > 1:
        d = np.linalg.norm(off[:, None] - off[None], axis=-1)
        np.fill_diagonal(d, np.inf)
        assert d.min() >= 2.0 - 1e-9  # no two slots closer than the spacing


def test_flight_generators_shapes_and_behaviour() -> None:
    s = straight_flight(5, start=(0, 0, 3), end=(10, 0, 3), points=11)
    assert s.shape == (11, 5, 3)
    np.testing.assert_allclose(s[-1].mean(axis=0), [10, 0, 3], atol=ATOL_M)
    c = climb_flight(4, peak_altitude_m=8.0)
    assert c[..., 2].max() == pytest.approx(8.0) and c[0, :, 2].max() < 3.0
    r = circle_flight(6, radius_m=3.0)
    np.testing.assert_allclose(np.linalg.norm(r[..., :2] - [7.0, 5.3], axis=-1), 3.0, atol=1e-9)
    d = disperse_flight(9)
    spread = lambda p: np.ptp(p[:, 0]) + np.ptp(p[:, 1])  # noqa: E731
    assert spread(d[-1]) > 5 * spread(d[0])
    with pytest.raises(ConfigError, match="at least 1 UAV"):
        straight_flight(0)
    with pytest.raises(ConfigError, match="formation 'star'"):
        formation_offsets("star", 3)


def test_tiers_layouts_and_tags() -> None:
    for sep in TIERS_SEPARATIONS_M:
        sc = tiers_scene(sep)
        assert np.linalg.norm(sc.anchors[0] - sc.anchors[1]) == pytest.approx(sep)
    assert tiers_scene(0.6).anchors[0, 2] < tiers_scene(16.0).anchors[0, 2]
    assert tag_offsets(2).shape == (2, 3)
    with pytest.raises(ConfigError, match="1 or 2 tags"):
        tag_offsets(3)
    with pytest.raises(ConfigError, match="positive"):
        tiers_scene(0.0)


def test_tiers_flights() -> None:
    v = TiersFlight.VERTICAL.waypoints()
    assert v[-1, 2] == 30.0
    sq = TiersFlight.parse("square20").waypoints()
    assert np.ptp(sq[:, 0]) == 8.0 and np.all(sq[:, 2] == 20.0)
    p = sample_path(sq, 2.0, np.array([0.0, 2.0, 1e6]))
    np.testing.assert_allclose(p[1], sq[0] + [4.0, 0, 0])
    np.testing.assert_allclose(p[2], sq[-1])


def test_tdma_iterates_initiators_over_responders() -> None:
    s = tdma_schedule(2, 4, rate_hz=40.0, duration_s=1.0)
    assert s.cycles == 5
    assert list(s.initiator[:8]) == [0, 0, 0, 0, 1, 1, 1, 1]
    assert list(s.responder[:8]) == [0, 1, 2, 3, 0, 1, 2, 3]
    np.testing.assert_allclose(np.diff(s.times_s), 1 / 40.0)
    with pytest.raises(ConfigError, match="no complete round"):
        tdma_schedule(2, 4, 40.0, 0.1)
