"""``live replay:X`` and ``solve --track ekf`` on ``decode X`` run the same tracker: the same fixes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from live_helpers import ANCHORS_M

from uwbswarm.cli.main import main
from uwbswarm.io.tables import Anchors, write_anchors

SAME_M = 1e-9


def _capture(path: Path, frames: int) -> Path:
    from uwbswarm.device.scene import MovingScene
    from uwbswarm.device.sources import SceneSource

    source = SceneSource(MovingScene(n_tags=3), np.random.default_rng(8))
    path.write_bytes(b"".join(source.frame_at(i / 50.0).data for i in range(frames)))
    return path


def test_replay_and_solve_give_the_same_tracked_fixes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    anchors = write_anchors(Anchors(np.arange(1, 9), ANCHORS_M.copy()), tmp_path / "anchors.csv")
    capture = _capture(tmp_path / "capture.bin", frames=120)
    live_out = tmp_path / "live.ndjson"
    # One stated sigma, tag bias and process noise: live measures the scale as it goes, and solve measures
    # all three over the whole run.
    stated = ["--sigma", "0.1", "--tag-bias", "0", "--q", "1"]
    live_argv = ["-q", "live", f"replay:{capture}", "--anchors", str(anchors), *stated]
    assert main([*live_argv, "-o", str(live_out)]) == 0
    assert main(["decode", str(capture), "-o", str(tmp_path / "ranges.csv")]) == 0
    capsys.readouterr()
    records = [json.loads(line) for line in live_out.read_text().splitlines()]
    live = pd.DataFrame([r for r in records if r["type"] == "fix"])
    live = live.drop(columns="t").rename(columns={"t_device": "t", "tag": "tag_id"})
    pd.DataFrame({"t": np.unique(live["t"])}).to_csv(tmp_path / "at.csv", index=False)
    solved = tmp_path / "solved.csv"
    argv = ["solve", "--anchors", str(anchors), "--ranges", str(tmp_path / "ranges.csv"), "--track", "ekf"]
    argv += stated
    assert main([*argv, "--at", str(tmp_path / "at.csv"), "--max-age", "0.1", "-o", str(solved)]) == 0
    both = live.merge(pd.read_csv(solved), on=["t", "tag_id"], suffixes=("_live", "_solve"))
    assert len(both) == len(live) == 360
    for c in ("x", "y", "z", "vx", "vy", "vz"):
        np.testing.assert_allclose(both[f"{c}_live"], both[f"{c}_solve"], atol=SAME_M)
    np.testing.assert_allclose(
        np.array([s[0] for s in both["sigma"]]), both["sigma_x"], atol=SAME_M
    )  # the same covariance
    assert (both["status_live"] == both["status_solve"]).all()
    assert (both["status_live"] == "OK").mean() > 0.9
