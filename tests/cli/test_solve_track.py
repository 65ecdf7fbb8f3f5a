"""``uwbswarm solve --track ekf|smoother`` and ``--inter-ranges`` (the tracking and cooperative paths)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from uwbswarm.cli.main import main
from uwbswarm.io.tables import Anchors, InterRangeTable, RangeTable, write_anchors

SIGMA_M = 0.1
ANCHORS_M = np.array(
    [[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0], [0, 0, 7.9], [18, 0, 7.9], [18, 12, 7.9], [0, 12, 7.9]],
    dtype=float,
)


def _truth(n: int, k: int) -> np.ndarray:
    """(n, k, 3) smooth paths inside the box, 0.1 s apart."""
    t = np.arange(n) * 0.1
    phase = np.arange(k)[None, :]
    x = 9 + 4 * np.cos(0.2 * t[:, None] + phase)
    y = 6 + 3 * np.sin(0.2 * t[:, None] + phase)
    z = 3 + 0.5 * np.sin(0.1 * t[:, None] + phase)
    return np.stack([x, y, z], axis=-1)


def _write_scene(tmp: Path, rng: np.random.Generator, n: int = 120, k: int = 3) -> tuple[Path, Path, Path]:
    truth = _truth(n, k)
    true_r = np.linalg.norm(truth[:, :, None, :] - ANCHORS_M[None, None], axis=-1)
    ranges = true_r + rng.normal(0.0, SIGMA_M, true_r.shape)
    times = np.arange(n) * 0.1
    anchors = write_anchors(Anchors(np.arange(1, 9), ANCHORS_M), tmp / "anchors.csv")
    ranges_path = RangeTable.from_array(
        times, np.arange(1, k + 1), np.arange(1, 9), ranges, time_name="t"
    ).write(tmp / "ranges.csv")
    rows = [
        {"t": t, "tag_id": kk + 1, "x": p[0], "y": p[1], "z": p[2]}
        for i, t in enumerate(times)
        for kk, p in enumerate(truth[i])
    ]
    truth_path = tmp / "truth.csv"
    pd.DataFrame(rows).to_csv(truth_path, index=False)
    return anchors, ranges_path, truth_path


def _rmse(fixes: Path, truth: Path) -> float:
    f = pd.read_csv(fixes)
    t = pd.read_csv(truth)
    m = f.merge(t, on=["t", "tag_id"], suffixes=("", "_true"))
    e = m[["x", "y", "z"]].to_numpy() - m[["x_true", "y_true", "z_true"]].to_numpy()
    return float(np.sqrt(np.nanmean((e**2).sum(axis=1))))


def test_tracking_beats_per_epoch_fixes(tmp_path: Path) -> None:
    anchors, ranges, truth = _write_scene(tmp_path, np.random.default_rng(7))
    rmse = {}
    for track in ("none", "ekf", "smoother"):
        out = tmp_path / f"fixes_{track}.csv"
        assert (
            main(
                [
                    "solve",
                    "--anchors",
                    str(anchors),
                    "--ranges",
                    str(ranges),
                    "--track",
                    track,
                    "-o",
                    str(out),
                ]
            )
            == 0
        )
        table = pd.read_csv(out)
        assert len(table) == 120 * 3
        assert ("vx" in table.columns) == (track != "none")
        rmse[track] = _rmse(out, truth)
    assert rmse["ekf"] < 0.8 * rmse["none"]
    assert rmse["smoother"] < 0.8 * rmse["none"]


def test_inter_ranges_locate_tags_that_see_three_anchors(tmp_path: Path) -> None:
    rng = np.random.default_rng(11)
    n, k = 5, 6
    truth = _truth(n, k)
    true_r = np.linalg.norm(truth[:, :, None, :] - ANCHORS_M[None, None], axis=-1)
    ranges = true_r + rng.normal(0.0, SIGMA_M, true_r.shape)
    # Each tag hears only three anchors: alone it cannot be located in 3-D.
    for kk in range(k):
        ranges[:, kk, [(kk + j) % 8 for j in range(5)]] = np.nan
    epochs = np.arange(1, n + 1)
    anchors = write_anchors(Anchors(np.arange(1, 9), ANCHORS_M), tmp_path / "anchors.csv")
    rpath = RangeTable.from_array(epochs, np.arange(1, k + 1), np.arange(1, 9), ranges).write(
        tmp_path / "r.csv"
    )
    inter = np.linalg.norm(truth[:, :, None] - truth[:, None, :], axis=-1)
    a, b = np.triu_indices(k, 1)
    rows = {
        "epoch": np.repeat(epochs, len(a)),
        "tag_a": np.tile(a + 1, n),
        "tag_b": np.tile(b + 1, n),
        "range_m": (inter[:, a, b] + rng.normal(0.0, SIGMA_M, (n, len(a)))).reshape(-1),
    }
    ipath = InterRangeTable.from_frame(pd.DataFrame(rows)).write(tmp_path / "inter.csv")

    alone = tmp_path / "alone.csv"
    assert main(["solve", "--anchors", str(anchors), "--ranges", str(rpath), "-o", str(alone)]) == 0
    assert (pd.read_csv(alone)["status"] == "TOO_FEW_RANGES").all()

    joint = tmp_path / "joint.csv"
    assert (
        main(
            [
                "solve",
                "--anchors",
                str(anchors),
                "--ranges",
                str(rpath),
                "--inter-ranges",
                str(ipath),
                "--tag-bias",
                "0",
                "-o",
                str(joint),
            ]
        )
        == 0
    )
    # (--tag-bias 0: unbiased radios. Three anchors do not determine a tag's bias, and the prior's mean,
    # +0.2 m, taken off these ranges puts the tags 0.55 m off, and says so: INCONSISTENT.)
    fixes = pd.read_csv(joint).sort_values(["epoch", "tag_id"])
    # Located through their neighbours; with 3 anchors per tag Gauss-Newton may still be creeping along a
    # flat valley after its iteration budget, which it reports as NOT_CONVERGED rather than hiding.
    assert fixes["status"].isin(["OK", "NOT_CONVERGED"]).all()
    assert (fixes["status"] == "OK").mean() >= 0.5
    err = fixes[["x", "y", "z"]].to_numpy().reshape(n, k, 3) - truth
    assert np.sqrt((err**2).sum(-1).mean()) < 0.5


def test_track_in_2d_with_a_known_height(tmp_path: Path) -> None:
    anchors, ranges, _ = _write_scene(tmp_path, np.random.default_rng(1), n=10, k=1)
    out = tmp_path / "f.csv"
    argv = ["solve", "--anchors", str(anchors), "--ranges", str(ranges), "--track", "ekf", "--2d"]
    assert main([*argv, "--height", "3", "-o", str(out)]) == 0
    fixes = pd.read_csv(out)
    located = np.isfinite(fixes["x"])
    assert located.all() and np.allclose(fixes["z"], 3.0) and (fixes["sigma_z"] < 1e-5).all()
