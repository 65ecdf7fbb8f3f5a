"""The emulated LinkTrack: end to end over a pseudo-terminal, replay, pacing, scene ranges, bad inputs."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from uwbswarm.device import (
    Emulator,
    FrameKind,
    MovingScene,
    Pacing,
    Recorder,
    ReplaySource,
    SceneSource,
    open_serial,
    roundtrip,
    split_frames,
)
from uwbswarm.errors import ConfigError
from uwbswarm.protocol import AnchorFrame0, NodeFrame2, NodeFrame3, decode_stream, encode_frame
from uwbswarm.protocol.capture import read_capture

NOISE_STD_M = 0.05
# Ranges are within 5 sigma of the truth plus the wire's rounding (cm for ANCHOR_FRAME0, mm for NODE frames).
RANGE_TOL_M = 5 * NOISE_STD_M + 0.005
WAIT_S = 10.0  # generous ceiling for anything that should take well under a second


def _record_until_done(emu: Emulator, output: Path) -> bytes:
    """Read the emulator's port with the recorder until it has finished and every byte arrived."""
    deadline = time.monotonic() + WAIT_S
    with Recorder(emu.path, output) as rec:
        while not (emu.finished and rec.bytes_in >= emu.bytes_sent):
            assert time.monotonic() < deadline, f"only {rec.bytes_in} of {emu.bytes_sent} bytes arrived"
            rec.poll()
    return output.read_bytes()


@pytest.mark.parametrize(
    ("kind", "cls"), [("anchor", AnchorFrame0), ("node2", NodeFrame2), ("node3", NodeFrame3)]
)
def test_end_to_end_every_frame_arrives_intact(tmp_path: Path, kind: str, cls: type) -> None:
    res = roundtrip(duration_s=0.6, tags=4, seed=3, output=tmp_path / "cap.bin", frame=kind)
    sent = [f.data for f in res.frames_sent]
    assert len(sent) == 30
    data = res.capture.read_bytes()
    assert res.intact and data == b"".join(sent)
    assert res.bytes_sent == res.bytes_received == len(data)
    decoded = decode_stream(data)
    assert decoded.stats.bytes_skipped == 0 and decoded.stats.failed_checks == 0
    assert [encode_frame(f) for f in decoded.frames] == sent
    assert all(isinstance(f, cls) for f in decoded.frames)
    # the live decoder in the recorder saw the same
    assert res.record.summary.frames_by_type == {cls.FRAME_TYPE.name: 30}
    # ANCHOR_FRAME0 names A0..A7 by slot (anchor_id 1..8), NODE frames by module id (0..7).
    if kind == "anchor":
        assert res.record.summary.tags_seen == (0, 1, 2, 3)
        assert res.record.summary.anchors_seen == tuple(range(1, 9))
    else:
        assert res.record.summary.tags_seen == (0,)
        assert res.record.summary.anchors_seen == tuple(range(8))
    assert res.truth_m.shape == (30, 4, 3) and res.times_s[1] == pytest.approx(0.02)


def test_scene_ranges_match_the_true_distances() -> None:
    scene = MovingScene(n_tags=6, noise_std_m=NOISE_STD_M)
    for kind in FrameKind:
        source = SceneSource(scene, np.random.default_rng(11), kind=kind, rate_hz=50.0)
        errors = []
        for item, _ in zip(source.frames(), range(100), strict=False):
            assert item.truth_m is not None
            true = np.linalg.norm(item.truth_m[:, None, :] - scene.anchors_m[None], axis=-1)  # (K, 8)
            frame = decode_stream(item.data).frames[0]
            if isinstance(frame, AnchorFrame0):
                got = np.array([b.dis_m for b in frame.blocks[: scene.n_tags]])
                assert [b.id for b in frame.valid_tags()] == list(range(scene.n_tags))
                errors.append(got - true)
            else:
                assert isinstance(frame, NodeFrame2 | NodeFrame3)
                assert frame.id == 0 and frame.local_time_ms == round(item.time_s * 1000)
                got = np.array([n.dis_m for n in sorted(frame.nodes, key=lambda n: n.id)])
                errors.append(got - true[0])
        err = np.concatenate([e.ravel() for e in errors])
        assert np.abs(err).max() < RANGE_TOL_M, kind
        # the noise is really there (not a copy of the truth) and unbiased
        assert 0.5 * NOISE_STD_M < err.std() < 1.5 * NOISE_STD_M
        assert abs(err.mean()) < 0.3 * NOISE_STD_M


def test_scene_frames_are_reproducible_from_the_seed() -> None:
    scene = MovingScene(n_tags=3)

    def first(seed: int) -> list[bytes]:
        src = SceneSource(scene, np.random.default_rng(seed))
        return [f.data for f, _ in zip(src.frames(), range(5), strict=False)]

    assert first(5) == first(5)
    assert first(5) != first(6)


def _messy_capture(n: int) -> tuple[bytes, list[bytes]]:
    """n scene frames with garbage between them, a corrupted frame and a partial frame at the end."""
    src = SceneSource(MovingScene(n_tags=2), np.random.default_rng(0), kind="node3")
    frames = [f.data for f, _ in zip(src.frames(), range(n), strict=False)]
    broken = bytearray(frames[0])
    broken[-1] ^= 0xFF  # bad checksum: the decoder must drop it
    blob = b"\x00\x55junk" + b"".join(f + b"\xaa" for f in frames[:3]) + bytes(broken)
    blob += b"".join(frames[3:]) + frames[0][:10]
    return blob, frames


def test_replay_gives_the_same_bytes(tmp_path: Path) -> None:
    blob, frames = _messy_capture(12)
    capture = tmp_path / "in.bin"
    capture.write_bytes(blob)
    assert [p.data for p in split_frames(blob)] == frames
    emu = Emulator.from_capture(capture, rate_hz=100.0).start()
    try:
        out = _record_until_done(emu, tmp_path / "out.bin")
    finally:
        emu.stop()
    assert out == b"".join(frames)
    assert emu.frames_count == len(frames) and emu.truth()[1].shape == (0, 0, 3)


def test_replay_loops_and_counts(tmp_path: Path) -> None:
    _, frames = _messy_capture(3)
    emu = Emulator.from_capture(b"".join(frames), rate_hz=200.0, loop=True, count=7).start()
    try:
        out = _record_until_done(emu, tmp_path / "out.bin")
    finally:
        emu.stop()
    assert out == b"".join((frames * 3)[:7])


def test_replay_paced_by_local_time() -> None:
    src = SceneSource(MovingScene(n_tags=1), np.random.default_rng(0), kind="node3", rate_hz=10.0)
    data = b"".join(f.data for f, _ in zip(src.frames(), range(4), strict=False))
    by_clock = ReplaySource(data, rate_hz=1000.0, pacing="local-time")
    by_rate = ReplaySource(data, rate_hz=1000.0, pacing=Pacing.RATE)
    np.testing.assert_allclose([f.time_s for f in by_clock.frames()], [0.0, 0.1, 0.2, 0.3])
    np.testing.assert_allclose([f.time_s for f in by_rate.frames()], [0.0, 0.001, 0.002, 0.003])


def test_stream_waits_for_a_reader_and_pauses_when_it_leaves() -> None:
    with Emulator.from_scene(tags=2, rate_hz=100.0, settle_s=0.05) as emu:
        time.sleep(0.2)
        assert emu.frames_count == 0  # nobody listening: nothing written, nothing lost
        port = open_serial(emu.path)
        deadline = time.monotonic() + WAIT_S
        while emu.frames_count < 5:
            assert time.monotonic() < deadline
            port.read(4096)
        port.close()
        time.sleep(0.1)
        paused_at = emu.frames_count
        time.sleep(0.2)
        assert emu.frames_count <= paused_at + 1
    # frames are numbered without gaps and their stream times follow the rate
    times = [f.time_s for f in emu.frames_sent]
    assert [f.index for f in emu.frames_sent] == list(range(len(times)))
    np.testing.assert_allclose(np.diff(times), 0.01)


def test_duration_limits_the_stream(tmp_path: Path) -> None:
    emu = Emulator.from_scene(tags=1, rate_hz=50.0, duration_s=0.1).start()
    try:
        _record_until_done(emu, tmp_path / "d.bin")
    finally:
        emu.stop()
    assert emu.frames_count == 5  # t = 0, 0.02, ..., 0.08


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: Emulator.from_scene(frame="node9"), "expected one of anchor, node2, node3"),
        (lambda: Emulator.from_scene(rate_hz=0.0), "rate is 0.0 Hz"),
        (lambda: Emulator.from_scene(tags=31), "n_tags is 31"),
        (lambda: Emulator.from_scene(count=-1), "count is -1"),
        (lambda: Emulator.from_scene(duration_s=0.0), "duration is 0.0"),
        (lambda: Emulator.from_capture(b"\x00" * 100), "no complete NLink frame in 100 byte"),
        (lambda: Emulator.from_capture(b"", pacing="wallclock"), "expected one of rate, local-time"),
        (
            lambda: SceneSource(MovingScene(n_tags=2), np.random.default_rng(0), tag_index=2),
            "tag_index is 2",
        ),
    ],
)
def test_bad_emulator_inputs(make: object, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        make()  # type: ignore[operator]


def test_scene_needs_eight_anchors() -> None:
    scene = MovingScene(n_tags=1, anchors_m=np.array([[0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 3.0]]))
    with pytest.raises(ConfigError, match="exactly 8"):
        SceneSource(scene, np.random.default_rng(0))


def test_replay_of_a_dataset_capture(tmp_path: Path, zhang_root: Path) -> None:
    # A Technical_validation stream: raw serial reads in the dataset's hex .mat form, starting mid-frame.
    mats = sorted((zhang_root / "Technical_validation" / "Range_error").rglob("data_hex*.mat"))
    if not mats:
        pytest.skip("no Technical_validation data_hex*.mat files in the shared copy")
    emu = Emulator.from_capture(mats[0], rate_hz=500.0, count=60).start()
    try:
        out = _record_until_done(emu, tmp_path / "replayed.bin")
    finally:
        emu.stop()
    expected = [p.data for p in split_frames(read_capture(mats[0]))][:60]
    assert len(expected) == 60 and out == b"".join(expected)
