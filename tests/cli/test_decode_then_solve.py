"""``uwbswarm decode X -o r.csv`` then ``uwbswarm solve --ranges r.csv``: for every capture kind the decoder
knows, the decoded table is the range contract that ``solve`` reads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.io

from uwbswarm.cli.main import main
from uwbswarm.device.scene import ZHANG_OUTDOOR_ANCHORS_M
from uwbswarm.io.tables import Anchors, write_anchors
from uwbswarm.protocol import AnchorFrame0
from uwbswarm.protocol.capture import bytes_to_hex_chars

FIX_M = 0.05  # exact ranges, rounded to the wire's millimetres


def _uavs() -> np.ndarray:
    return ZHANG_OUTDOOR_ANCHORS_M.mean(axis=0) + np.arange(7)[:, None] * [1.0, 0.5, 0.0]


def _frames(ids: list[int]) -> bytes:
    dis = np.linalg.norm(_uavs()[:, None, :] - ZHANG_OUTDOOR_ANCHORS_M[None], axis=-1)
    return b"".join(
        AnchorFrame0.from_ranges(dis, tag_ids=ids, local_time_ms=20 * i).encode() for i in range(3)
    )


@pytest.mark.parametrize("kind", ["zhang-mat", "raw-bin"])
def test_decode_output_solves(kind: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    anchors = write_anchors(Anchors(np.arange(1, 9), ZHANG_OUTDOOR_ANCHORS_M.copy()), tmp_path / "a.csv")
    if kind == "zhang-mat":
        # The dataset's id bytes are not UAV ids: a hex capture is read by block position (tag k + 1).
        capture = tmp_path / "data_hex_orgin_ch2.mat"
        frames = _frames([0, 0, 1, 0, 1, 0xFF, 1])
        scipy.io.savemat(capture, {"data_hex_orgin_ch2": bytes_to_hex_chars(frames)})
        expected = {k + 1: k for k in range(7)}
    else:
        capture = tmp_path / "capture.bin"
        capture.write_bytes(_frames(list(range(10, 17))))  # a raw stream: the blocks' own ids
        expected = {10 + k: k for k in range(7)}
    ranges = tmp_path / "r.csv"
    assert main(["decode", str(capture), "-o", str(ranges)]) == 0
    out = tmp_path / "fixes.csv"
    assert main(["solve", "--anchors", str(anchors), "--ranges", str(ranges), "-o", str(out)]) == 0
    capsys.readouterr()
    fixes = pd.read_csv(out)
    assert set(fixes["tag_id"]) == set(expected) and (fixes["status"] == "OK").all()
    uavs = _uavs()
    for tag, k in expected.items():
        err = fixes.loc[fixes["tag_id"] == tag, ["x", "y", "z"]].to_numpy() - uavs[k]
        assert np.abs(err).max() < FIX_M
