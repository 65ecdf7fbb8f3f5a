"""Mirrors of nearly coplanar anchors: found after the fact, resolved by the side prior or flagged."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from uwbswarm.estimate import Status
from uwbswarm.io.tables import Anchors, RangeTable
from uwbswarm.pipeline import SolveOptions, solve_ranges
from uwbswarm.solvers.mirror import near_mirror

#: Floor anchors on tripods: 0-0.12 m apart in height, not coplanar to any solver.
TRIPODS = np.array([[0, 0, 0], [10, 0, 0.08], [10, 10, 0.03], [0, 10, 0.12]], dtype=float)
BOX = np.array(
    [[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0], [0, 0, 7.9], [18, 0, 7.9], [18, 12, 7.9], [0, 12, 7.9]],
    dtype=float,
)
COV = np.diag([0.01, 0.01, 0.04])


def _ranges(
    anchors: np.ndarray, t: np.ndarray, truth: np.ndarray, rng: np.random.Generator, stagger: float
) -> RangeTable:
    """Ranges with noise 0.1 m from a tag at ``truth`` (t.size, 3) to each anchor, anchor m's ranges
    ``stagger * m`` seconds after the tag's times."""
    rows = [
        pd.DataFrame(
            {
                "t": t + stagger * m,
                "tag_id": 1,
                "anchor_id": m + 1,
                "range_m": np.linalg.norm(truth - a, axis=1) + rng.normal(0, 0.1, t.size),
            }
        )
        for m, a in enumerate(anchors)
    ]
    return RangeTable.from_frame(pd.concat(rows, ignore_index=True))


def test_a_fix_below_tripod_anchors_goes_above_them() -> None:
    below = np.array([[4.0, 6.0, -1.9]])
    vel = np.array([[1.0, 0.0, 0.5]])
    got = near_mirror(TRIPODS, below, COV[None], 0.1, velocities=vel)
    assert got.moved.tolist() == [True] and str(got.side) == "above"
    assert got.positions[0, 2] > 1.9
    # The mirror predicts every range within 3 cm: the same fix as far as ranges of 0.1 m noise tell.
    r = np.linalg.norm(below - TRIPODS, axis=1)
    assert np.abs(np.linalg.norm(got.positions - TRIPODS, axis=1) - r).max() < 0.03
    assert got.velocities is not None and got.velocities[0, 2] < 0  # reflected with the position
    np.testing.assert_allclose(np.linalg.eigvalsh(got.covariance[0]), np.linalg.eigvalsh(COV), atol=1e-12)
    # A stated side wins over the default; a fix on the stated side stays where it is.
    stay = near_mirror(TRIPODS, below, COV[None], 0.1, side="below")
    assert not stay.moved.any() and np.array_equal(stay.positions, below)
    down = near_mirror(TRIPODS, got.positions, COV[None], 0.1, side="below")
    assert down.moved.tolist() == [True] and down.positions[0, 2] < -1.8


def test_resolved_mirrors_and_tails_are_left_alone() -> None:
    # Eight anchors in a box: the mirror's ranges differ by metres.
    box = near_mirror(BOX, np.array([[9.0, 6.0, 1.5]]), COV[None], 0.1)
    assert not box.moved.any() and not box.ambiguous.any()
    # Anchors at 0.5 and 3 m around a tag 0.18 m below their plane: the "mirror" 0.36 m away differs in
    # its ranges as much as the covariance says (a point in the tails, not a second solution).
    saddle = np.array([[0, 0, 0.5], [10, 0, 3.0], [10, 10, 0.5], [0, 10, 3.0]])
    tail = near_mirror(saddle, np.array([[5.0, 4.0, 1.57]]), np.diag([0.002, 0.002, 0.126**2])[None], 0.18)
    assert not tail.moved.any()
    # No estimate, nothing done.
    none = near_mirror(TRIPODS, np.full((1, 3), np.nan), np.full((1, 3, 3), np.nan), 0.1)
    assert not none.moved.any() and not none.ambiguous.any()


def test_a_tilted_nearly_coplanar_layout_without_a_side_is_ambiguous() -> None:
    wall = TRIPODS[:, [2, 0, 1]]  # the same anchors on a wall (plane x ~ 0): no default side
    got = near_mirror(wall, np.array([[2.0, 4.0, 6.0]]), COV[None], 0.1)
    assert got.side is None and got.ambiguous.tolist() == [True] and not got.moved.any()


@pytest.mark.parametrize("track", ["none", "ekf"])
def test_tripod_anchors_give_no_ok_estimate_below_the_floor(track: str) -> None:
    """Every solver sees four anchors of full rank; without the check 40 % of the OK estimates of a tag
    flying 2 m above them lay in the mirror, 2 m below the floor and 4 m from the truth."""
    rng = np.random.default_rng(4)
    t = np.arange(300) * 0.1
    truth = np.stack([5 + 3 * np.sin(0.2 * t), 5 + 2 * np.cos(0.3 * t), 2 + 0.3 * np.sin(0.5 * t)], axis=1)
    table = _ranges(TRIPODS, t, truth, rng, stagger=0.02)
    run = solve_ranges(
        Anchors(np.arange(1, 5), TRIPODS),
        table,
        options=SolveOptions(track=track, tag_bias=0.0),  # unbiased radios: no prior mean taken off
    )
    est = run.estimates[0]
    ok = est.status[:, 0] == Status.OK
    assert ok.mean() > 0.5
    assert (est.positions[ok, 0, 2] > 0.5).all()
    if track == "none":
        # Their starts take the height from the ranges on the side above (gauss_newton._thin_starts), so
        # few fixes are left for the side prior to move; any it moves go above.
        assert not any("moved to the side below" in n for n in run.notes)
    else:
        # The tracker keeps the side itself (its starts and checks too): nothing is left to move, and
        # its windowed checks no longer disagree with it (it was OK 70 % of the time, INCONSISTENT else).
        assert ok.mean() > 0.9
    # The noise scale is measured after the side prior: fixes flipping between the mirrors read as
    # 0.34 m of noise. The truth is 0.1 m: within 10 % of that prior it is not even said.
    scale = [float(n.split("range noise scale ")[1].split(" m")[0]) for n in run.notes if "noise scale" in n]
    assert not scale or scale[0] < 0.13


def test_nearly_collinear_anchors_in_2d_flag_the_fixes_mirror() -> None:
    """Height known, four anchors within 0.2 m of a 12 m line and a tag 4-6 m to one side: 2 % of the
    fixes came out OK on the other side of the line, 8-10 m off. Now every fix whose mirror the ranges
    do not resolve (one range per anchor: q = 7) is AMBIGUOUS; tracks keep their side and are left as
    they are (their covariance holds about one set of ranges across the line, not their history)."""
    line = np.array([[0, 0, 1.0], [4, 0.2, 1.0], [8, -0.15, 1.0], [12, 0.1, 1.0]])
    rng = np.random.default_rng(3)
    t = np.arange(600) * 0.1
    truth = np.stack([6 + 3 * np.sin(0.2 * t), 5 + np.cos(0.3 * t), np.ones(t.size)], axis=1)
    table = _ranges(line, t, truth, rng, stagger=0.01)
    fixes = solve_ranges(Anchors(np.arange(1, 5), line), table, options=SolveOptions(height=1.0))
    status = fixes.estimates[0].status[:, 0]
    assert (status != Status.OK).all() and (status == Status.AMBIGUOUS).mean() > 0.95
    assert any("nearly collinear line (2-D)" in n for n in fixes.notes)
    track = solve_ranges(
        Anchors(np.arange(1, 5), line), table, options=SolveOptions(height=1.0, track="ekf")
    ).estimates[0]
    ok = track.status[:, 0] == Status.OK
    assert ok.mean() > 0.9 and (track.positions[ok, 0, 1] > 2.0).all()
