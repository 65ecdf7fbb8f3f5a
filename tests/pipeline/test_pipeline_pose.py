"""Rigid-body poses through the pipeline (seed 001, Eq. 3): per fix and tracked, from the library and CLI."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from uwbswarm.cli.main import main
from uwbswarm.errors import ConfigError
from uwbswarm.estimate import Status
from uwbswarm.io.tables import Anchors, RangeTable
from uwbswarm.pipeline import SolveOptions, solve_ranges
from uwbswarm.pipeline.pose import Body

ANCHORS = np.array(
    [
        [0, 0, 0.3],
        [12, 0, 2.6],
        [12, 9, 0.2],
        [0, 9, 2.9],
        [6, -1, 1.4],
        [6, 10, 0.8],
        [-1, 4, 2.0],
        [13, 5, 1.1],
    ],
    dtype=float,
)
OFFSETS = np.array([[0.4, 0.0, 0.0], [-0.4, 0.0, 0.0], [0.0, 0.3, 0.05]])
SIGMA_M = 0.05


def _pose(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = np.stack([6 + 3 * np.cos(0.25 * t), 4.5 + 3 * np.sin(0.25 * t), 1.5 + 0.0 * t], axis=-1)
    return p, 0.25 * t + np.pi / 2  # heading along the circle


def _ranges(rng: np.random.Generator, offsets: np.ndarray, duration: float = 20.0) -> pd.DataFrame:
    rows = []
    for k, b in enumerate(offsets):
        for m in range(len(ANCHORS)):
            t = np.cumsum(rng.uniform(0.8, 1.2, int(duration * 20)) / 20.0)
            t = t[t < duration]
            p, yaw = _pose(t)
            tag = p + Rotation.from_euler("z", yaw[:, None]).apply(b)
            r = np.linalg.norm(tag - ANCHORS[m], axis=1) + rng.normal(0, SIGMA_M, len(t))
            rows.append(pd.DataFrame({"t": t, "tag_id": k + 1, "anchor_id": m + 1, "range_m": r}))
    return pd.concat(rows, ignore_index=True)


def _yaw_error(quat: np.ndarray, t: np.ndarray) -> np.ndarray:
    yaw = Rotation.from_quat(quat).as_euler("zyx")[:, 0]
    return np.angle(np.exp(1j * (yaw - _pose(t)[1])))


@pytest.mark.parametrize("track", ["none", "ekf", "smoother"])
def test_pose_of_a_two_tag_body(track: str) -> None:
    frame = _ranges(np.random.default_rng(1), OFFSETS[:2])
    body = Body(7, np.array([1, 2]), OFFSETS[:2])
    opts = SolveOptions(track=track, bodies=(body,), sigma=SIGMA_M)
    run = solve_ranges(Anchors(np.arange(1, 9), ANCHORS), RangeTable.from_frame(frame), options=opts)
    est = run.estimates[0]
    assert est.tag_ids.tolist() == [7] and est.orientation is not None
    ok = est.status[:, 0] == Status.OK
    assert ok.mean() > 0.9
    late = ok & (est.times > 2.0)
    p, _ = _pose(est.times[late])
    err = np.linalg.norm(est.positions[late, 0] - p, axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.15
    assert np.sqrt(np.mean(_yaw_error(est.orientation[late, 0], est.times[late]) ** 2)) < np.radians(15)


def test_full_pose_of_a_three_tag_body_and_the_cli(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    frame = _ranges(np.random.default_rng(2), OFFSETS)
    Anchors(np.arange(1, 9), ANCHORS).to_frame().to_csv(tmp_path / "a.csv", index=False)
    frame.to_csv(tmp_path / "r.csv", index=False)
    pd.DataFrame({"tag_id": [1, 2, 3], "x": OFFSETS[:, 0], "y": OFFSETS[:, 1], "z": OFFSETS[:, 2]}).to_csv(
        tmp_path / "body.csv", index=False
    )
    base = ["solve", "--anchors", str(tmp_path / "a.csv"), "--ranges", str(tmp_path / "r.csv")]
    out = tmp_path / "pose.tum"
    assert (
        main(
            [
                *base,
                "--pose",
                "--tag-offsets",
                str(tmp_path / "body.csv"),
                "--track",
                "smoother",
                "-o",
                str(out),
            ]
        )
        == 0
    )
    rows = np.loadtxt(out)
    assert rows.shape[1] == 8
    err = _yaw_error(rows[:, 4:], rows[:, 0])
    assert np.sqrt(np.mean(err[rows[:, 0] > 2] ** 2)) < np.radians(10)
    assert main([*base, "--pose", "-o", str(tmp_path / "x.csv")]) == 1
    assert "--tag-offsets" in capsys.readouterr().err


def test_bad_bodies() -> None:
    with pytest.raises(ConfigError, match="at least 2 tags"):
        Body(1, np.array([1]), np.zeros((1, 3)))
    frame = _ranges(np.random.default_rng(3), OFFSETS[:2], duration=2.0)
    opts = SolveOptions(bodies=(Body(1, np.array([1, 9]), OFFSETS[:2]),))
    with pytest.raises(ConfigError, match="tag_id \\[9\\] has no ranges"):
        solve_ranges(Anchors(np.arange(1, 9), ANCHORS), RangeTable.from_frame(frame), options=opts)
