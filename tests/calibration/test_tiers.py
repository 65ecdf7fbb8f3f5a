"""The TIERS case-4 recording (8 static nodes ranging all-to-all, mocap of nodes 1-7), read from its bag."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from uwbswarm.calibration import calibrate_anchors
from uwbswarm.io.bags import read_bag

#: Measured 0.134 m RMS over nodes 1-7 after a Procrustes fit (benchmarks/bench_calibration.py); the check
#: allows for library changes that move it by a centimetre or two, not for a layout that went wrong.
RMS_BOUND_M = 0.16


def test_case4_layout_matches_mocap(tiers_root: Path) -> None:
    bag = read_bag(
        tiers_root / "case4_test1" / "ros1" / "test1.bag",
        truth_topics={f"/vrpn_client_node/turtlebot{k}/pose": k for k in range(1, 8)},
    )
    cal = calibrate_anchors(bag.inter, dim=2)
    assert cal.determined.all() and cal.dim == 2
    # Every robot stands still for the whole recording (node 8 too, on turtlebot 5): no node may be found
    # moving, although links 2-4 and others switch between multipath modes decimetres apart.
    assert not cal.moving.any() and np.isinf(cal.link_cut).all()
    assert bag.truth is not None
    truth = bag.truth.frame.groupby("tag_id")[["x", "y"]].mean()
    rows = np.searchsorted(cal.ids, truth.index.to_numpy())
    p, q = cal.positions[rows, :2], truth.to_numpy()
    pc, qc = p.mean(axis=0), q.mean(axis=0)
    u, _, vt = np.linalg.svd((p - pc).T @ (q - qc))
    e = np.linalg.norm((p - pc) @ (u @ vt) - (q - qc), axis=1)
    assert float(np.sqrt(np.mean(e**2))) < RMS_BOUND_M


def test_case4_delays_per_node_are_not_fitted_to_nothing(tiers_root: Path) -> None:
    """Asked for a delay per node (21 unknowns on 28 links), the fit may not reject its redundancy away:
    it used to drop 6 links, leave 1 degree of freedom and report sigmas of 6-45 mm for errors of
    0.2-0.8 m. Now at most half the redundancy goes, and the notes say a common delay predicts better."""
    bag = read_bag(tiers_root / "case4_test1" / "ros1" / "test1.bag")
    cal = calibrate_anchors(bag.inter, dim=2, delays="node")
    assert int(cal.rejected.sum()) <= (28 - 21) // 2
    assert np.nanmedian(cal.sigma[:, :2][cal.sigma[:, :2] > 0]) > 0.1
    assert any("one common delay predicts each link from the others better" in n for n in cal.notes)
    # The links' leave-one-out errors exceed what the per-node model expects: its sigmas are scaled up.
    assert any("leave-one-out prediction errors are" in n for n in cal.notes)
    common = calibrate_anchors(bag.inter, dim=2, delays="common")
    assert not any("leave-one-out prediction errors are" in n for n in common.notes)


def test_case2_flight_does_not_bend_the_plate(tiers_root: Path) -> None:
    """Tags flying above 4 responders on a flat plate (all at z = 0.21 m): the whole flight fitted the
    ranges best with the plate bent 0.5-0.7 m (two responders below it, two above) and a delay of 0.99 m,
    which made every tracked fix worse against the mocap. Its two halves do not repeat that: the anchors
    stay at the survey and the note says why."""
    from uwbswarm.calibration import calibrate_flight
    from uwbswarm.io.tables import Anchors

    bag = read_bag(
        tiers_root / "case2_inside_over_parallel" / "ros1" / "over_parallel_2023-03-24-18-17-29.bag",
        anchor_topics={f"/platform_0{k}": k for k in range(1, 5)},
    )
    assert bag.anchors is not None and bag.ranges is None
    from uwbswarm.io.tables import RangeTable

    frame = bag.inter.frame
    tag_rows = frame[frame["node_b"].isin([5, 6]) & frame["node_a"].isin([1, 2, 3, 4])]
    ranges = RangeTable.from_frame(
        tag_rows.rename(columns={"node_a": "anchor_id", "node_b": "tag_id"})[
            ["t", "tag_id", "anchor_id", "range_m"]
        ]
    )
    cal = calibrate_flight(Anchors(bag.anchors.ids, bag.anchors.positions), ranges)
    np.testing.assert_array_equal(cal.anchors, bag.anchors.positions)
    assert any("the two halves of the flight do not repeat" in n for n in cal.notes)
    # Kept at the survey: the table written says nothing of them beyond it (empty sigmas), so solve uses
    # them as it would the survey.
    frame = cal.anchors_frame()
    assert frame[["sigma_x", "sigma_y", "sigma_z"]].isna().all().all()
