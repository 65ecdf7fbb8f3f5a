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
