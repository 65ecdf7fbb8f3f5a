"""Helpers shared by the protocol tests: vector bytes and a pool of valid frames of every type."""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

from uwbswarm.protocol import (
    AnchorFrame0,
    AnchorRange,
    AoaNode,
    AoaNodeFrame0,
    ErrorFrame0,
    NodeData,
    NodeFrame0,
    NodeFrame1,
    NodeFrame2,
    NodeFrame3,
    NodeFrame4,
    NodeFrame5,
    NodeFrame6,
    NodePosition,
    NodeRange,
    SettingFrame0,
    SystemCommonFrame0,
    TagFrame0,
    TagRanges,
)
from uwbswarm.protocol.wire import check_sum

#: Vectors that are not LinkTrack frames (TOFSense laser sensors): out of the scope of uwbswarm.protocol.
NOT_LINKTRACK = ("TOFSENSE_FRAME0", "TOFSENSE_M_FRAME0")


def vector_bytes(vector: dict[str, Any]) -> bytes:
    return bytes.fromhex(vector["hex"])


def synthetic_frames() -> list[bytes]:
    """One or more valid encoded frames of every supported type (no shared data needed)."""
    rng = np.random.default_rng(7)
    dis = rng.uniform(0.5, 30.0, size=(3, 8))
    dis[0, 5:] = np.nan
    frames = [
        AnchorFrame0.from_ranges(dis, tag_ids=[0, 4, 9], local_time_ms=1000, system_time_ms=2000),
        AnchorFrame0.from_ranges(dis[:1], local_time_ms=1020, system_time_ms=2020, voltage_v=4.7),
        NodeFrame0(id=3, nodes=(NodeData(1, 2, b"hello"), NodeData(2, 7, b""))),
        NodeFrame1(id=1, system_time_ms=5, local_time_ms=6, nodes=(NodePosition(2, 3, (1.0, -2.5, 0.25)),)),
        NodeFrame2.from_ranges(2, [0, 1, 2, 3], [3.1, 4.2, float("nan"), 5.5], 10, 20, pos_m=(1.0, 2.0, 0.5)),
        NodeFrame3.from_ranges(1, [0, 1, 2], [1.234, 2.345, 3.456], 30, 40, fp_rssi_db=[-90.5, -91, -85]),
        NodeFrame4(id=3, tags=(TagRanges(2, 4.4, (AnchorRange(0, 2.445), AnchorRange(1, 1.748))),)),
        AoaNodeFrame0(nodes=(AoaNode(1, 0, 0.767, 0.5, -80.0, -75.5),)),
        NodeFrame5(id=1, nodes=(NodeRange(3, 123456789, 2.85, -90.5, -79.5),)),
        NodeFrame6(id=3190013547, nodes=(NodeData(3, 3203972638, bytes(range(6))),)),
        SettingFrame0(id=2, update_rate_hz=50),
        ErrorFrame0(error_type=0b1001, error_marks=(1, 2, 3)),
        SystemCommonFrame0(product_version_raw=(17, 0), firmware_version_raw=(162, 2, 0, 4)),
        NodeFrame3.from_ranges(4, [], [], 50, 60),
        TagFrame0(
            id=1,
            role=2,
            pos_m=(2.702, -0.091, 1.0),
            vel_mps=(-0.0038, -0.0006, 0.0),
            dis_m=(3.125, 5.539, 6.861, 4.684, 0.0, 0.0, 0.0, 0.0),
            gyro_radps=(0.5, 0.25, -0.125),
            acc_mps2=(0.0, 9.75, 0.0),
            angle_rad=(0.0, 0.0, 0.0),
            quaternion=(1.0, 0.0, 0.0, 0.0),
            local_time_ms=44556,
            system_time_ms=71627,
            eop_m=(0.11, 0.16, 2.55),
            voltage_v=4.948,
        ),
    ]
    return [f.encode() for f in frames]


def anchor_flight(
    n: int, seed: int, tags: int = 4, step_ms: int = 20, speed_mps: float = 3.0
) -> list[AnchorFrame0]:
    """A plausible ANCHOR_FRAME0 stream: ``tags`` tags flying at up to ``speed_mps`` per axis among 8 anchors,
    2 cm noise.

    Blocks 0..tags-1 carry tag ids 2, 4, 6, ...; the local clock advances ``step_ms`` per frame.
    """
    rng = np.random.default_rng(seed)
    anchors = rng.uniform([-20, -20, 0], [20, 20, 5], (8, 3))
    start = rng.uniform([-10, -10, 1], [10, 10, 4], (tags, 3))
    velocity = rng.uniform(-speed_mps, speed_mps, (tags, 3))
    frames = []
    for i in range(n):
        pos = start + velocity * (i * step_ms / 1000.0)
        dis = np.linalg.norm(pos[:, None, :] - anchors[None, :, :], axis=2) + rng.normal(0, 0.02, (tags, 8))
        frames.append(
            AnchorFrame0.from_ranges(
                dis,
                tag_ids=2 * np.arange(1, tags + 1),
                positions_m=pos,
                local_time_ms=5_000 + step_ms * i,
                system_time_ms=90_000 + step_ms * i,
            )
        )
    return frames


def iot_frame(nodes: list[bytes]) -> bytes:
    """An IOT_FRAME0: 6A 00, u16 length, uid, system_time, io_status, node count, node blocks, sum."""
    blocks = b""
    for user in nodes:
        # uid u32, dis int24 (x1000 m), two int16 angles (x100 deg), fp and rx rssi, user length, user bytes
        blocks += (
            struct.pack("<I", 0xA1B2C3D4)
            + (2500).to_bytes(3, "little")
            + struct.pack("<hhBBB", 1234, -56, 170, 160, len(user))
            + user
        )
    length = 14 + len(blocks) + 1
    body = b"\x6a\x00" + struct.pack("<HIIBB", length, 7, 123456, 1, len(nodes)) + blocks
    return body + bytes((check_sum(body),))
