"""The tidy range table built from frame objects, for every ranging frame type."""

from __future__ import annotations

import numpy as np
import pytest

from uwbswarm.errors import FrameError
from uwbswarm.protocol import (
    AnchorFrame0,
    AnchorRange,
    AoaNode,
    AoaNodeFrame0,
    NodeFrame4,
    NodeFrame5,
    NodeRange,
    SettingFrame0,
    TagFrame0,
    TagRanges,
)
from uwbswarm.protocol.ranges import ranges_from_frames


def _tag_frame() -> TagFrame0:
    zeros = (0.0, 0.0, 0.0)
    return TagFrame0(
        1,
        2,
        zeros,
        zeros,
        (3.125, 0.0, 6.861, 0, 0, 0, 0, 0),
        zeros,
        zeros,
        zeros,
        (1, 0, 0, 0),
        10,
        0,
        zeros,
        5.0,
    )


def test_every_ranging_frame_type_gives_rows() -> None:
    frames = [
        SettingFrame0(),  # counted in frame_index, no rows
        AnchorFrame0.from_ranges(np.array([[1.5] + [np.nan] * 7]), tag_ids=[6], system_time_ms=2000),
        _tag_frame(),
        NodeFrame4(
            id=3,
            system_time_ms=4000,
            tags=(TagRanges(2, 4.4, (AnchorRange(0, 2.445), AnchorRange(1, 1.748))),),
        ),
        NodeFrame5(id=9, system_time_ms=5000, nodes=(NodeRange(3, 70000, 2.85, -90.5, -79.5),)),
        AoaNodeFrame0(id=4, local_time_ms=6000, nodes=(AoaNode(1, 0, 0.767, 0.5, -80.0, -75.5),)),
    ]
    table = ranges_from_frames(frames, offsets=[0, 10, 20, 30, 40, 50])
    rows = table[["frame_index", "offset", "tag_id", "anchor_id", "range_m"]].values.tolist()
    assert rows == [
        [1, 10, 6, 0, 1.5],
        [2, 20, 1, 0, 3.125],
        [2, 20, 1, 2, 6.861],
        [3, 30, 2, 0, 2.445],
        [3, 30, 2, 1, 1.748],
        [4, 40, 9, 70000, 2.85],
        [5, 50, 4, 0, 0.767],
    ]
    assert table["frame_type"].astype(str).tolist()[-1] == "AOA_NODE_FRAME0"
    assert table["time_s"].tolist() == [2.0, 0.01, 0.01, 4.0, 4.0, 5.0, 6.0]
    np.testing.assert_array_equal(table["rx_rssi_db"].to_numpy()[-2:], [-79.5, -75.5])
    assert np.isnan(table["fp_rssi_db"].to_numpy()[:5]).all()


def test_empty_and_mismatched_inputs() -> None:
    empty = ranges_from_frames([])
    assert list(empty.columns) == [
        "frame_index",
        "offset",
        "frame_type",
        "time_s",
        "tag_id",
        "anchor_id",
        "range_m",
    ]
    assert len(empty) == 0
    with pytest.raises(FrameError, match="2 offsets for 1 frames"):
        ranges_from_frames([SettingFrame0()], offsets=[0, 1])
    with pytest.raises(ValueError, match="expected one of vendor, positional"):
        ranges_from_frames([], view="diagonal")
