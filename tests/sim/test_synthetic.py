"""Synthetic Zhang dataset (written, read back, checked) and the TIERS campaign tables."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uwbswarm.cli.main import main
from uwbswarm.io import read_dataset
from uwbswarm.protocol.bulk import decode_anchor_frames
from uwbswarm.ranging.fit import fit_link_error_params
from uwbswarm.ranging.zhang import ZHANG_LINK_PARAMS
from uwbswarm.sim import (
    TiersFlight,
    simulate_tiers,
    simulate_zhang_campaign,
    write_tiers,
)

CM = 0.01


@pytest.fixture(scope="module")
def campaign_root(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    """Written once by the CLI; the same seed re-simulated in-process must be the same campaign."""
    root = tmp_path_factory.mktemp("synth") / "Data_set"
    assert (
        main(["simulate", "zhang2025", "-o", str(root), "--quick", "--seed", "11", "--format", "json"]) == 0
    )
    assert main(["dataset", "check", str(root)]) == 0
    return root, simulate_zhang_campaign(11, quick=True)


def test_synthetic_dataset_passes_check_and_reads_back(campaign_root: tuple[Path, object]) -> None:
    root, camp = campaign_root
    ds = read_dataset(root)
    assert not ds.problems, [str(p) for p in ds.problems[:5]]
    assert {f.label for f in ds.flights} == {"straight", "climb", "circle", "disperse"}
    sf = camp.flight("climb")  # type: ignore[attr-defined]
    fl = ds.flight("climb")
    np.testing.assert_allclose(fl.planned_m, sf.planned_m, atol=1e-12)
    got = fl.ranges_m(3)
    want = sf.ranges_m[3]
    np.testing.assert_allclose(got[np.isfinite(want)], want[np.isfinite(want)], atol=CM / 2 + 1e-9)
    # The authors' fixes are stored in centimetres.
    np.testing.assert_allclose(fl.fixes_m(3), sf.fixes_m[3], atol=1e-6, equal_nan=True)
    assert len(ds.static) == 2 * 2 * 4 * 7


def test_truth_and_inter_tables_written(campaign_root: tuple[Path, object]) -> None:
    root, camp = campaign_root
    truth = pd.read_csv(root / "Synthetic_truth" / "Flying_straight_truth.csv")
    assert len(truth) == 30 * 7 * 4 and set(truth["channel"]) == {2, 3, 4, 5}
    inter = pd.read_csv(root / "Synthetic_truth" / "Flying_straight_inter_ranges.csv")
    assert (inter["node_a"] < inter["node_b"]).all()
    sf = camp.flight("straight")  # type: ignore[attr-defined]
    t = sf.truth_m[2]
    d = np.linalg.norm(t[0, 0] - t[0, 1])
    row = inter[(inter.epoch == 1) & (inter.node_a == 1) & (inter.node_b == 2) & (inter.channel == 2)]
    assert abs(float(row["range_m"].iloc[0]) - d) < 1.0  # measured, not computed from fixes


def test_synthetic_errors_resemble_the_model() -> None:
    camp = simulate_zhang_campaign(4, static=True, quick=True, flights=["straight"])
    sf = camp.flight("straight")
    from uwbswarm.sim import zhang_scene

    err = sf.ranges_m[2] - zhang_scene(0).true_ranges(sf.truth_m[2])
    stale = np.mean(sf.ranges_m[2][1:] == sf.ranges_m[2][:-1])
    assert 0.12 < stale < 0.3
    assert np.nanmedian(err) > 0  # positive biases (LOS trend, NLOS) dominate
    # The fit on the synthetic static tests recovers the shipped LOS bias (within the link-offset spread).
    fitted = fit_link_error_params(camp.static_samples())
    for key, p in fitted.items():
        assert abs(p.los_bias0_m - ZHANG_LINK_PARAMS[key].los_bias0_m) < 0.35


def test_static_captures_decode_to_their_ranges() -> None:
    camp = simulate_zhang_campaign(2, quick=True, flights=[])
    for cap in camp.static[:20]:
        frames = decode_anchor_frames(cap.data)
        got = frames.dis_cm[:, 0, 0] / 100.0
        assert len(got) >= len(cap.ranges_m) - 2  # the cut may lose the first and last frame
        assert np.isin(np.round(got, 2), np.round(cap.ranges_m, 2)).all()


def test_campaign_is_reproducible() -> None:
    a = simulate_zhang_campaign(5, static=False, flights=["circle"])
    b = simulate_zhang_campaign(5, static=False, flights=["circle"])
    np.testing.assert_array_equal(a.flights[0].ranges_m[4], b.flights[0].ranges_m[4])


def test_tiers_campaign_tables(tmp_path: Path) -> None:
    camp = simulate_tiers(3, quick=True, separations_m=(1.2, 12.0), flights=[TiersFlight.SQUARE5], field=True)
    files = write_tiers(tmp_path, camp)
    assert (tmp_path / "square5_12m_epoch" / "ranges.csv") in files
    ranges = pd.read_csv(tmp_path / "square5_12m_epoch" / "ranges.csv")
    assert {"t", "tag_id", "anchor_id", "range_m"} <= set(ranges.columns)
    summ = camp.summary()
    pos = summ[(summ.metric == "positioning") & (summ.axis == "xy")].set_index("separation_m")["median_m"]
    assert pos[12.0] < pos[1.2]
    field = camp.field.summary() if camp.field else pd.DataFrame()
    vs_truth = field[(field.reference == "truth") & (field.axis == "z")].set_index("source")["median_m"]
    # Paper Fig. 6: UWB beats GNSS vertically; VIO is only valid at low altitude.
    assert vs_truth["uwb"] < vs_truth["gnss"]
    assert field.set_index("source").loc["vio", "valid_share"].max() < 0.5
