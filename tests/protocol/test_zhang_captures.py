"""The 1,120 static ranging captures of Zhang et al. 2025 (Technical_validation/Range_error) all decode.

Dataset documentation: 101,303 complete ANCHOR_FRAME0 frames in total, 659 of 1,120 files start aligned.
The default run decodes every 8th file in bulk and compares bulk with the stream decoder on every 40th
(reading the 1,120 .mat files alone takes 5-20 s on the shared machine); the slow tests do every file, check
the totals, and print the frame count per file (``pytest -m slow -s``).
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest

from uwbswarm.protocol import AnchorFrame0, decode_stream
from uwbswarm.protocol.bulk import decode_anchor_frames
from uwbswarm.protocol.capture import read_capture

N_FILES = 1120
TOTAL_FRAMES = 101_303
ALIGNED_FILES = 659
BULK_STEP = 8  # default run: bulk on every 8th file (140 files)
SAMPLE_STEP = 40  # default run: stream-vs-bulk on every 40th file (28 files)


@cache
def _files(root: Path) -> tuple[Path, ...]:
    return tuple(sorted((root / "Technical_validation" / "Range_error").rglob("data_hex*.mat")))


def _assert_stream_equals_bulk(path: Path) -> int:
    data = read_capture(path)
    bulk = decode_anchor_frames(data)
    stream = decode_stream(data, chunk_size=4096, checks=None)
    assert stream.offsets == bulk.offsets.tolist(), path
    assert set(stream.stats.frames_by_type) == {"ANCHOR_FRAME0"}, path
    frames = [f for f in stream.frames if isinstance(f, AnchorFrame0)]
    np.testing.assert_array_equal(np.array([f.positional_distances_cm() for f in frames]), bulk.dis_cm)
    np.testing.assert_array_equal([f.local_time_ms for f in frames], bulk.local_time_ms)
    s = stream.stats
    assert s.bytes_in == s.frame_bytes + s.bytes_skipped + s.truncated_tail_bytes
    return len(bulk)


def _check_bulk(files: tuple[Path, ...]) -> tuple[int, int]:
    """Decode each file in bulk, check what the dataset is known to hold; return (frames, aligned files)."""
    counts = {}
    aligned = 0
    for path in files:
        arr = decode_anchor_frames(read_capture(path))
        assert len(arr) > 0, path
        # One tag (block 0, id 0, 0xFF in the odd frame where it was not heard) ranged by A0 (role ANCHOR).
        assert np.isin(arr.block_id[:, 0], [0, 0xFF]).all() and (arr.block_id[:, 1:] == 0xFF).all(), path
        assert (arr.block_id[:, 0] == 0).any() and (arr.node_role == 1).all(), path
        # Clocks advance (mostly by 20 ms; some files show 220 ms or ~1 s steps: frames the PC did not read).
        assert (np.diff(arr.local_time_ms) > 0).all(), path
        counts[path] = len(arr)
        aligned += int(arr.offsets[0] == 0)
    return sum(counts.values()), aligned


def test_the_captures_are_all_there(zhang_root: Path) -> None:
    assert len(_files(zhang_root)) == N_FILES


def test_a_sample_of_captures_decodes_in_bulk(zhang_root: Path) -> None:
    files = _files(zhang_root)[::BULK_STEP]
    frames, _ = _check_bulk(files)
    assert frames > 35 * len(files)  # the shortest file holds 35 frames


@pytest.mark.slow
def test_every_capture_decodes_in_bulk(zhang_root: Path) -> None:
    frames, aligned = _check_bulk(_files(zhang_root))
    assert frames == TOTAL_FRAMES
    assert aligned == ALIGNED_FILES


def test_stream_and_bulk_agree_on_a_sample(zhang_root: Path) -> None:
    files = _files(zhang_root)[::SAMPLE_STEP]
    assert sum(_assert_stream_equals_bulk(p) for p in files) > 0


def test_golden_stream_file(zhang_root: Path) -> None:
    path = zhang_root / "Technical_validation/Range_error/Indoor_Range_error/Indoor_NLOS_CH5/7/data_hex10.mat"
    res = decode_stream(read_capture(path)[:3500])
    assert res.offsets == [512, 1408, 2304]


@pytest.mark.slow
def test_stream_and_bulk_agree_on_every_capture(zhang_root: Path) -> None:
    total = 0
    for path in _files(zhang_root):
        n = _assert_stream_equals_bulk(path)
        print(f"{path.relative_to(zhang_root)}\t{n}")
        total += n
    assert total == TOTAL_FRAMES
