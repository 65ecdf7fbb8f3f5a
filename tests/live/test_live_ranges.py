from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from uwbswarm.errors import ConfigError
from uwbswarm.live.ranges import anchors_from_setting, frame_ranges
from uwbswarm.protocol import (
    AnchorFrame0,
    AnchorRange,
    NodeFrame2,
    NodeFrame3,
    NodeFrame4,
    NodeRange,
    Role,
    SettingFrame0,
    SystemCommonFrame0,
    TagFrame0,
    TagRanges,
    decode_frame,
    encode_frame,
)

ATOL_M = 1e-3  # wire resolution of NODE frames (mm); ANCHOR_FRAME0 is cm
TABLE = np.arange(1, 9)  # anchors 1..8, as the dataset numbers them: LinkTrack A_j is anchor_id j + 1
MODULE_IDS = np.arange(8)  # the anchors' own module ids, which NODE frames carry


def _wire(frame: object) -> object:
    """Through the bytes and back, as the pipeline sees it."""
    return decode_frame(encode_frame(frame))  # type: ignore[arg-type]


def test_anchor_frame_valid_blocks_and_missing_distances() -> None:
    dis = np.array([[1.0, 2.0, np.nan, 4.0, 5.0, 6.0, 7.0, 8.0], [9.0] * 8])
    frame = _wire(AnchorFrame0.from_ranges(dis, tag_ids=[5, 9]))
    fr = frame_ranges(frame, TABLE)
    assert fr is not None
    assert fr.tag_ids.tolist() == [5, 9]  # the vendor view (a device's stream): tag = id byte
    np.testing.assert_allclose(fr.ranges, dis, atol=0.01)  # cm on the wire, NaN where 0
    assert fr.dropped == 0
    positional = frame_ranges(frame, TABLE, view="positional")
    assert positional is not None and positional.tag_ids.tolist() == [1, 2]


def test_columns_follow_the_table_ids_in_any_order() -> None:
    dis = np.arange(1.0, 9.0)[None, :]
    frame = _wire(AnchorFrame0.from_ranges(dis))
    fr = frame_ranges(frame, [8, 7, 6, 5, 4, 3, 2, 1])
    assert fr is not None
    np.testing.assert_allclose(fr.ranges[0], dis[0, ::-1], atol=0.01)


def test_a_range_to_an_anchor_the_table_lacks_is_a_clear_error() -> None:
    frame = _wire(AnchorFrame0.from_ranges(np.full((1, 8), 3.0)))
    # A table numbered 0..7 (the modules' ids) read against ANCHOR_FRAME0: A7 is anchor_id 8.
    with pytest.raises(ConfigError, match=r"ANCHOR_FRAME0 has ranges to anchor_id \[8\].*0, 1, 2") as exc:
        frame_ranges(frame, MODULE_IDS)
    assert "\n" not in str(exc.value) and "A_j" in str(exc.value)
    with pytest.raises(ConfigError, match=r"anchor_id \[7, 8\]"):
        frame_ranges(frame, np.arange(1, 7))
    node = _wire(NodeFrame3.from_ranges(node_id=1, anchor_ids=[0, 1], distances_m=[1.0, 2.0]))
    with pytest.raises(ConfigError, match=r"NODE_FRAME3 has ranges to anchor_id \[0\].*module id"):
        frame_ranges(node, TABLE)


def test_tag_frame() -> None:
    frame = TagFrame0(
        id=3, role=Role.TAG, pos_m=(0.0, 0.0, 0.0), vel_mps=(0.0, 0.0, 0.0),
        dis_m=(1.5, 0.0, 2.5, 0.0, 0.0, 0.0, 0.0, 3.25), gyro_radps=(0.0,) * 3, acc_mps2=(0.0,) * 3,
        angle_rad=(0.0,) * 3, quaternion=(1.0, 0.0, 0.0, 0.0), local_time_ms=1234, system_time_ms=0,
        eop_m=(0.0,) * 3, voltage_v=5.0,
    )  # fmt: skip
    fr = frame_ranges(_wire(frame), TABLE)
    assert fr is not None and fr.tag_ids.tolist() == [3] and fr.local_time_ms == 1234
    np.testing.assert_allclose(fr.ranges[0, [0, 2, 7]], [1.5, 2.5, 3.25], atol=ATOL_M)
    assert np.isnan(fr.ranges[0, [1, 3, 4, 5, 6]]).all()


@pytest.mark.parametrize("cls", [NodeFrame2, NodeFrame3])
def test_node_frames_by_anchor_id(cls: type) -> None:
    frame = cls.from_ranges(node_id=4, anchor_ids=[2, 0, 7], distances_m=[3.0, 4.5, 6.25], local_time_ms=77)
    # A block describing another tag: an inter-UAV range.
    extra = (NodeRange(Role.TAG, 1, 2.0, -80.0, -78.0, frame.nodes[0].reserved),)
    frame = dataclasses.replace(frame, nodes=frame.nodes + extra)
    fr = frame_ranges(_wire(frame), MODULE_IDS)  # NODE frames keep the modules' own ids
    assert fr is not None and fr.tag_ids.tolist() == [4] and fr.local_time_ms == 77
    np.testing.assert_allclose(fr.ranges[0, [0, 2, 7]], [4.5, 3.0, 6.25], atol=ATOL_M)
    assert np.isnan(fr.ranges[0, [1, 3, 4, 5, 6]]).all()
    assert fr.dropped == 0
    assert fr.peers == ((4, 1, pytest.approx(2.0, abs=ATOL_M)),)


def test_a_node_with_only_inter_node_ranges_still_has_a_row() -> None:
    frame = NodeFrame2.from_ranges(node_id=4, anchor_ids=[0], distances_m=[1.0])
    peer = NodeRange(Role.TAG, 1, 2.0, -80.0, -78.0, frame.nodes[0].reserved)
    fr = frame_ranges(_wire(dataclasses.replace(frame, nodes=(peer,))), MODULE_IDS)
    assert fr is not None and fr.tag_ids.tolist() == [4] and np.isnan(fr.ranges).all() and len(fr.peers) == 1


def test_node_frame4_tags_and_anchors() -> None:
    frame = NodeFrame4(id=3, tags=(TagRanges(2, 4.4, (AnchorRange(0, 2.445), AnchorRange(3, 1.709))),))
    fr = frame_ranges(_wire(frame), MODULE_IDS)
    assert fr is not None and fr.tag_ids.tolist() == [2]
    np.testing.assert_allclose(fr.ranges[0, [0, 3]], [2.445, 1.709], atol=ATOL_M)


def test_other_frames_carry_no_ranges() -> None:
    assert frame_ranges(SystemCommonFrame0(), TABLE) is None
    assert frame_ranges(SettingFrame0(), TABLE) is None
    with pytest.raises(ConfigError, match="at least one anchor"):
        frame_ranges(SettingFrame0(), [])


def test_anchors_from_setting_skips_invalid() -> None:
    invalid = (-8388.0, -8388.0, -8388.0)
    coords = ((0.0, 0.0, 0.0), (18.0, 0.0, 0.0), invalid, (0.0, 12.0, 7.9)) + (invalid,) * 6
    frame = _wire(SettingFrame0(anchors_m=coords, anchor_group_index=1))
    ids, positions = anchors_from_setting(frame)  # type: ignore[arg-type]
    assert ids.tolist() == [11, 12, 14]  # A10, A11, A13 are anchor_id 11, 12, 14 (A_j -> j + 1)
    np.testing.assert_allclose(positions, [coords[0], coords[1], coords[3]], atol=ATOL_M)


def test_anchor_frame_duplicate_ids_and_block_numbering() -> None:
    dis = np.array([[1.0] * 8, [2.0] * 8, [3.0] * 8])
    frame = _wire(AnchorFrame0.from_ranges(dis, tag_ids=[0, 1, 0]))  # ids repeat, as in the Zhang captures
    by_id = frame_ranges(frame, TABLE, view="vendor")
    assert by_id is not None and by_id.tag_ids.tolist() == [0, 1] and by_id.dropped == 8
    np.testing.assert_allclose(by_id.ranges[:, 0], [1.0, 2.0], atol=0.01)  # the first block of id 0 wins
    by_block = frame_ranges(frame, TABLE, view="positional")
    assert by_block is not None and by_block.tag_ids.tolist() == [1, 2, 3]
    np.testing.assert_allclose(by_block.ranges[:, 0], [1.0, 2.0, 3.0], atol=0.01)
