"""ANCHOR_FRAME0 plausibility checks: each check rejects its corruption, real discontinuities pass."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from protocol_samples import anchor_flight

from uwbswarm.errors import ConfigError
from uwbswarm.protocol import AnchorFrame0, AnchorTag, NodeFrame3, decode_stream
from uwbswarm.protocol.plausibility import AnchorChecks, AnchorScreen, Fate

N_FRAMES = 20
BAD = 10  # the frame each corruption hits


def _encode(frames: list[AnchorFrame0]) -> bytes:
    return b"".join(f.encode() for f in frames)


def _with_block(frame: AnchorFrame0, k: int, **changes: object) -> AnchorFrame0:
    blocks = list(frame.blocks)
    blocks[k] = dataclasses.replace(blocks[k], **changes)  # type: ignore[arg-type]
    return dataclasses.replace(frame, blocks=tuple(blocks))


def _dis(frame: AnchorFrame0, k: int, j: int, value: float) -> AnchorFrame0:
    dis = list(frame.blocks[k].dis_m)
    dis[j] = value
    return _with_block(frame, k, dis_m=tuple(dis))


def test_a_clean_flight_passes_whole() -> None:
    frames = anchor_flight(N_FRAMES, seed=1)
    res = decode_stream(_encode(frames), chunk_size=700)
    assert res.frames == frames and res.stats.implausible == {}


def _corrupt(kind: str, f: AnchorFrame0) -> AnchorFrame0:
    if kind == "range":
        return _dis(f, 1, 3, 600.0)  # beyond the rated 500 m
    if kind == "role":
        return _with_block(f, 2, role=3)  # a valid block must be a TAG
    if kind == "id":
        return _with_block(f, 0, id=f.blocks[0].id ^ 0x10)
    if kind == "node":
        return dataclasses.replace(f, node_id=f.node_id ^ 0x01)
    if kind == "time back":
        return dataclasses.replace(f, local_time_ms=f.local_time_ms - 4096)
    if kind == "time forward":
        return dataclasses.replace(f, local_time_ms=f.local_time_ms + (1 << 20))
    if kind == "distance jump":
        return _dis(f, 3, 5, f.blocks[3].dis_m[5] + 5.12)  # bit 9 of the centimetres
    assert kind == "position jump"
    pos = f.blocks[1].pos_m
    return _with_block(f, 1, pos_m=(pos[0], pos[1] + 8.388, pos[2]))  # bit 23 of the int24 mm


@pytest.mark.parametrize(
    ("kind", "check"),
    [
        ("range", "range"),
        ("role", "block"),
        ("id", "block"),
        ("node", "node"),
        ("time back", "local_time"),
        ("time forward", "local_time"),
        ("distance jump", "jump"),
        ("position jump", "jump"),
    ],
)
def test_each_check_rejects_its_corruption_and_only_that_frame(kind: str, check: str) -> None:
    frames = anchor_flight(N_FRAMES, seed=2)
    damaged = [*frames[:BAD], _corrupt(kind, frames[BAD]), *frames[BAD + 1 :]]
    res = decode_stream(_encode(damaged), chunk_size=333)
    assert res.frames == frames[:BAD] + frames[BAD + 1 :]
    assert res.stats.implausible == {check: 1}
    assert res.stats.frame_bytes + res.stats.bytes_skipped == res.stats.bytes_in


def test_a_real_step_in_the_distances_is_kept() -> None:
    """A multipath step that stays (the next frame agrees with it) costs nothing."""
    frames = anchor_flight(N_FRAMES, seed=3)
    stepped = frames[:BAD] + [_dis(f, 0, 2, f.blocks[0].dis_m[2] + 6.0) for f in frames[BAD:]]
    res = decode_stream(_encode(stepped))
    assert res.frames == stepped and res.stats.implausible == {}


@pytest.mark.parametrize("times", ["reset", "sparse", "stuck"])
def test_clock_discontinuities_and_sparse_captures_are_kept(times: str) -> None:
    frames = anchor_flight(N_FRAMES, seed=4)
    if times == "reset":  # the node restarted: its clock begins again near 0
        frames = frames[:BAD] + [
            dataclasses.replace(f, local_time_ms=20 * i) for i, f in enumerate(frames[BAD:])
        ]
    elif times == "sparse":  # frames a minute or two apart, as in the Zhang 2025 flight captures
        frames = anchor_flight(N_FRAMES, seed=4, step_ms=97_000, speed_mps=0.05)
    else:  # a frame builder that leaves the clock at 0
        moving = anchor_flight(N_FRAMES, seed=4, step_ms=9000, speed_mps=0.5)
        frames = [dataclasses.replace(f, local_time_ms=0) for f in moving]
    res = decode_stream(_encode(frames))
    assert res.frames == frames and res.stats.implausible == {}


def test_a_corrupted_first_frame_does_not_lock_the_stream_out() -> None:
    frames = anchor_flight(N_FRAMES, seed=5)
    first = _dis(frames[0], 0, 0, frames[0].blocks[0].dis_m[0] + 40.0)
    res = decode_stream(_encode([first, *frames[1:]]))
    assert res.frames[1:] == frames[1:]


def test_a_frame_held_at_the_end_is_rejected_and_the_frames_behind_it_kept() -> None:
    frames = anchor_flight(5, seed=6)
    last = _dis(frames[-1], 0, 0, frames[-1].blocks[0].dis_m[0] + 20.0)
    node = NodeFrame3.from_ranges(1, [0, 1], [2.5, 3.5], 10, 20)
    data = _encode([*frames[:-1], last]) + node.encode()
    res = decode_stream(data, chunk_size=100)
    assert res.frames == [*frames[:-1], node]  # in stream order
    assert res.stats.implausible == {"jump": 1} and res.stats.pending_bytes == 0


def test_a_tag_that_comes_and_goes_costs_nothing() -> None:
    frames = anchor_flight(N_FRAMES, seed=7)
    gone = AnchorTag(0xFF, 0xFF, (0.0, 0.0, 0.0), (0.0,) * 8)
    flicker = [_with_block(f, 1, **dataclasses.asdict(gone)) if i % 2 else f for i, f in enumerate(frames)]
    res = decode_stream(_encode(flicker))
    assert res.frames == flicker and res.stats.implausible == {}


def test_single_bit_flips_lose_at_most_the_flipped_frame() -> None:
    """Seeded flips over the payload: the other frames all come out, in order, at their offsets; flips in
    the four valid blocks (bytes 2..109) are mostly caught."""
    rng = np.random.default_rng(8)
    frames = anchor_flight(12, seed=8)
    data = _encode(frames)
    bad = 6
    others = [(896 * i, f) for i, f in enumerate(frames) if i != bad]
    rejected = 0
    for trial in range(400):
        pos = bad * 896 + int(rng.integers(2, 110) if trial % 2 else rng.integers(2, 895))
        flipped = bytearray(data)
        flipped[pos] ^= 1 << int(rng.integers(0, 8))
        res = decode_stream(bytes(flipped))
        pairs = list(zip(res.offsets, res.frames, strict=True))
        assert [p for p in pairs if p[0] != 896 * bad] == others, pos
        rejected += res.stats.implausible_frames if trial % 2 else 0
    assert rejected > 80  # of 200 flips in the valid blocks


def test_the_screen_states_its_decisions() -> None:
    frames = anchor_flight(4, seed=9)
    screen = AnchorScreen()
    assert screen.judge(frames[0]) == (Fate.NONE, Fate.EMIT)
    odd = _dis(frames[1], 0, 0, 90.0)
    assert screen.judge(odd) == (Fate.NONE, Fate.HOLD) and screen.holding
    assert screen.judge(frames[2]) == (Fate.DROP, Fate.EMIT)
    assert screen.rejected == {"jump": 1}
    assert screen.reject_alone(_dis(frames[3], 0, 0, 501.0)) == "range"


def test_limits_must_be_positive() -> None:
    with pytest.raises(ConfigError, match=r"field 'max_step_m' is -1\.0; expected a positive number"):
        AnchorChecks(max_step_m=-1.0)


def test_real_captures_lose_almost_nothing(zhang_root: Path) -> None:
    """Every 20th Zhang 2025 hex capture: the checks reject under 1 frame in 1000 of the real frames."""
    from uwbswarm.protocol import read_capture

    files = sorted(zhang_root.rglob("data_hex*.mat"))[::20]
    frames = lost = 0
    for path in files:
        data = read_capture(path)
        plain = decode_stream(data, checks=None)
        checked = decode_stream(data)
        frames += len(plain.frames)
        lost += len(plain.frames) - len(checked.frames)
    assert frames > 1000 and lost <= frames / 1000, (lost, frames)
