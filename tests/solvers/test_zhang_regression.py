"""Regression: the anchor-referenced LLS reproduces the Zhang et al. authors' stored fixes exactly.

Read straight from the shared copy with scipy.io.loadmat: Anchors (uint16 cm, 3 x 8), per point and channel
Dis_anchor_label_chN (uint16 cm, 8 x 7: row = anchor, column = UAV, 0 = missing) and Position_label_chN
(double cm, 7 x 3; spelled position_label_chN in Flying_straight/Flying_point1).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.io

from uwbswarm.solvers import FixStatus, solve_anchor_ref_lls

MATCH_M = 1e-3  # required agreement with the authors' fixes
FLIGHTS = ("Flying_straight", "Flying_climb")
CHANNELS = (2, 3, 4, 5)


def _load(path: Path, name: str) -> np.ndarray:
    """The variable ``name`` (case-insensitive: file and variable spellings differ in the dataset)."""
    data = scipy.io.loadmat(path)
    found = {k.lower(): k for k in data if not k.startswith("__")}
    return np.asarray(data[found[name.lower()]])


def _position_file(folder: Path, ch: int) -> tuple[Path, str]:
    for stem in (f"Position_label_ch{ch}", f"position_label_ch{ch}"):
        if (folder / f"{stem}.mat").is_file():
            return folder / f"{stem}.mat", stem
    raise FileNotFoundError(f"{folder}: no Position_label_ch{ch}.mat")


@pytest.mark.parametrize("flight", FLIGHTS)
def test_anchor_ref_reproduces_authors_fixes(zhang_root: Path, flight: str) -> None:
    anchors = _load(zhang_root / "Environment0" / "Anchors.mat", "Anchors").astype(float).T / 100.0
    base = zhang_root / "Raw_data" / "Environment0" / flight
    worst, count = 0.0, 0
    for point in range(1, 31):
        folder = base / f"Flying_point{point}"
        for ch in CHANNELS:
            dis = _load(
                folder / "Distance_Anchor_Label" / f"Dis_anchor_label_ch{ch}.mat", f"Dis_anchor_label_ch{ch}"
            )
            assert dis.shape == (8, 7) and dis.dtype == np.uint16
            path, stem = _position_file(folder / "Position_Label", ch)
            authors = _load(path, stem) / 100.0  # (7, 3) m
            ranges = dis.T.astype(float) / 100.0  # (UAV, anchor) m; 0 = missing
            res = solve_anchor_ref_lls(anchors, ranges)
            assert (res.status == FixStatus.OK).all()
            err = np.abs(res.positions - authors).max()
            assert err < MATCH_M, (flight, point, ch, err)
            worst = max(worst, err)
            count += 7
    assert count == 30 * 4 * 7


def test_zero_ranges_are_dropped_like_the_authors() -> None:
    anchors = np.array([[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0], [0, 0, 7.9], [18, 0, 7.9]], float)
    p = np.array([5.0, 4.0, 3.0])
    r = np.linalg.norm(p - anchors, axis=1)
    r[2] = 0.0
    res = solve_anchor_ref_lls(anchors, r)
    np.testing.assert_allclose(res.positions, p, atol=1e-9)
    assert res.n_used == 5
