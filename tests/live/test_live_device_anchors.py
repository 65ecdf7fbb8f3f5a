"""Anchors from the stream: the emulator's SETTING_FRAME0, ``live`` without ``--anchors``, the emulator's
announcement of its scene."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from uwbswarm.cli.emulate import _announce_scene
from uwbswarm.cli.main import main
from uwbswarm.device.emulator import Emulator
from uwbswarm.device.scene import ZHANG_OUTDOOR_ANCHORS_M, MovingScene
from uwbswarm.device.sources import SceneSource
from uwbswarm.io.tables import read_anchors
from uwbswarm.live.ranges import anchors_from_setting
from uwbswarm.protocol import SettingFrame0, StreamDecoder

#: SETTING_FRAME0 carries coordinates in millimetres.
WIRE_M = 1e-3


def _frames(source: SceneSource, n: int) -> list[list[object]]:
    it = source.frames()
    out = []
    for _ in range(n):
        decoder = StreamDecoder()  # each emitted chunk on its own: feed, then flush what it holds
        out.append([*decoder.feed(next(it).data), *decoder.flush()])
    return out


def test_anchor_stream_carries_the_anchors_at_the_start_and_then_periodically() -> None:
    scene = MovingScene(n_tags=2)
    frames = _frames(SceneSource(scene, np.random.default_rng(0), settings_every=5), 11)
    with_setting = [i for i, fr in enumerate(frames) if isinstance(fr[0], SettingFrame0)]
    assert with_setting == [0, 5, 10]
    assert all(len(fr) == (2 if i in with_setting else 1) for i, fr in enumerate(frames))
    setting = frames[0][0]
    assert isinstance(setting, SettingFrame0)
    ids, positions = anchors_from_setting(setting)
    assert ids.tolist() == list(range(1, 9))  # A0..A7 are anchor_id 1..8, as in ANCHOR_FRAME0 rows
    np.testing.assert_allclose(positions, ZHANG_OUTDOOR_ANCHORS_M, atol=WIRE_M)


def test_node_frames_carry_no_setting() -> None:
    # NODE frames name anchors by module id (0..7): announcing 1..8 beside them would shift every anchor.
    source = SceneSource(MovingScene(n_tags=2), np.random.default_rng(0), kind="node2", settings_every=1)
    assert source.settings_every is None
    assert all(len(fr) == 1 for fr in _frames(source, 3))


def test_live_takes_the_anchors_from_the_emulator(capsys: pytest.CaptureFixture[str]) -> None:
    emu = Emulator.from_scene(tags=2, seed=4, settings_every_s=1.0).start()
    try:
        code = main(["live", emu.path, "--json", "--track", "none", "--duration", "1.0"])
    finally:
        emu.stop()
    captured = capsys.readouterr()
    assert code == 0, captured.err
    lines = [json.loads(x) for x in captured.out.splitlines()]
    anchors = [r for r in lines if r["type"] == "anchors"]
    assert anchors and anchors[-1]["ids"] == list(range(1, 9))
    fixes = [r for r in lines if r["type"] == "fix"]
    assert fixes
    _, truth = emu.truth()
    for fix in fixes:
        error = np.linalg.norm(np.array([fix["x"], fix["y"], fix["z"]]) - truth[fix["seq"], fix["tag"]])
        assert error < 0.5, fix


def test_live_without_any_anchors_is_an_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    capture = tmp_path / "capture.bin"
    source = SceneSource(MovingScene(n_tags=2), np.random.default_rng(0))  # no SETTING_FRAME0
    it = source.frames()
    capture.write_bytes(b"".join(next(it).data for _ in range(20)))
    out = tmp_path / "out" / "fixes.ndjson"
    record = tmp_path / "again.bin"
    assert main(["-q", "live", f"replay:{capture}", "-o", str(out), "--record", str(record)]) == 1
    err = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(err) == 1
    assert "20 ranging frame(s)" in err[0] and "no anchor positions" in err[0] and "--anchors" in err[0]
    # The fixes output it made is gone with its folder (it held the run's status records); the capture of
    # the device's bytes stays, a replay for the next try with --anchors.
    assert not out.parent.exists()
    assert record.read_bytes() == capture.read_bytes()


def test_emulate_says_which_anchors_it_uses_and_writes_them(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "anchors.csv"
    _announce_scene(argparse.Namespace(tags=3, anchors_out=out, quiet=False), True)
    err = capsys.readouterr().err
    assert "anchor_id 1..8 = A0..A7" in err and "8 (0, 12, 7.9)" in err and "SETTING_FRAME0" in err
    anchors = read_anchors(out)
    assert anchors.ids.tolist() == list(range(1, 9))
    np.testing.assert_array_equal(anchors.positions, ZHANG_OUTDOOR_ANCHORS_M)


def test_emulated_node_frames_write_their_anchors_by_module_id(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # NODE frames name an anchor by its module id: a table numbered 1..8 was refused by live ("ranges to
    # anchor_id [0], which the anchors table does not have").
    out = tmp_path / "anchors.csv"
    _announce_scene(argparse.Namespace(tags=3, anchors_out=out, quiet=False), False, module_ids=True)
    assert "anchor_id 0..7 = A0..A7, their module ids" in capsys.readouterr().err
    assert read_anchors(out).ids.tolist() == list(range(8))
    from uwbswarm.cli.main import main

    rc = main(["emulate", "--replay", str(out), "--anchors-out", str(tmp_path / "b.csv")])
    assert rc == 1 and "--anchors-out with --replay" in capsys.readouterr().err
    assert not (tmp_path / "b.csv").exists()
