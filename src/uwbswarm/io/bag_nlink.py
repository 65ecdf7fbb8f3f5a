"""Nooploop's ROS driver (``nlink_parser``) in bags: its LinkTrack message types, and their ranges.

The driver publishes each LinkTrack frame it decodes as a message of the same name (field lists in
``docs/ros-messages.md``; a field means what the NLink frame's field of that name means). uwbswarm registers
the types from those lists (:data:`MSG_DEFINITIONS`), so a bag that stores no definitions still reads, and
turns the messages back into the frames' ranging columns (:class:`~uwbswarm.protocol.ranges.RangingFrames`).
:func:`~uwbswarm.protocol.ranges.ranges_from_frames` then assigns tags, anchors and times exactly as for
the frames' bytes off a serial port, in the vendor view:

- ``LinktrackNodeframe2`` / ``3``: one row per entry of ``nodes``; ``tag_id`` the message's ``id``,
  ``anchor_id`` the entry's ``id``, with its ``fp_rssi`` and ``rx_rssi``; an entry whose role is TAG is an
  inter-node range;
- ``LinktrackAnchorframe0``: the ``dis_arr`` of each tag in ``nodes``, ``tag_id`` the tag's ``id``,
  ``anchor_id`` slot + 1; 0 means no distance;
- ``LinktrackTagframe0``: its ``dis_arr``, ``tag_id`` the message's ``id``, ``anchor_id`` slot + 1.

The messages have no header. ``t`` is the bag's receive time, or with ``time="header"`` the module's own
``local_time`` clock (ms), the stamp the frame carried.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

import numpy as np

from uwbswarm.errors import DatasetError
from uwbswarm.protocol.linktrack import ANCHOR_BLOCKS, INVALID_ID
from uwbswarm.protocol.ranges import RangingFrames
from uwbswarm.protocol.wire import FrameType

__all__ = ["MSG_DEFINITIONS", "NLINK_RANGE_TYPES", "nlink_frames", "register_nlink"]

_PKG = "nlink_parser/msg"
#: ``.msg`` text of the driver's LinkTrack types, from the field lists of the message documentation.
MSG_DEFINITIONS: dict[str, str] = {
    f"{_PKG}/LinktrackNode0": "uint8 role\nuint8 id\nuint8[] data\n",
    f"{_PKG}/LinktrackNode1": "uint8 role\nuint8 id\nfloat32[3] pos_3d\n",
    f"{_PKG}/LinktrackNode2": "uint8 role\nuint8 id\nfloat32 dis\nfloat32 fp_rssi\nfloat32 rx_rssi\n",
    f"{_PKG}/LinktrackTag": "uint8 role\nuint8 id\nfloat32[3] pos_3d\nfloat32[8] dis_arr\n",
    f"{_PKG}/LinktrackNodeframe0": f"uint8 role\nuint8 id\n{_PKG}/LinktrackNode0[] nodes\n",
    f"{_PKG}/LinktrackNodeframe1": (
        "uint8 role\nuint8 id\nuint32 local_time\nuint32 system_time\nfloat32 voltage\n"
        f"{_PKG}/LinktrackNode1[] nodes\n"
    ),
    f"{_PKG}/LinktrackNodeframe2": (
        "uint8 role\nuint8 id\nuint32 local_time\nuint32 system_time\nfloat32 voltage\n"
        "float32[3] pos_3d\nfloat32[3] eop_3d\nfloat32[3] vel_3d\nfloat32[3] angle_3d\n"
        "float32[4] quaternion\nfloat32[3] imu_gyro_3d\nfloat32[3] imu_acc_3d\n"
        f"{_PKG}/LinktrackNode2[] nodes\n"
    ),
    f"{_PKG}/LinktrackNodeframe3": (
        "uint8 role\nuint8 id\nuint32 local_time\nuint32 system_time\nfloat32 voltage\n"
        f"{_PKG}/LinktrackNode2[] nodes\n"
    ),
    f"{_PKG}/LinktrackAnchorframe0": (
        "uint8 role\nuint8 id\nuint32 local_time\nuint32 system_time\nfloat32 voltage\n"
        f"{_PKG}/LinktrackTag[] nodes\n"
    ),
    f"{_PKG}/LinktrackTagframe0": (
        "uint8 role\nuint8 id\nuint32 local_time\nuint32 system_time\nfloat32 voltage\n"
        "float32[3] pos_3d\nfloat32[3] eop_3d\nfloat32[3] vel_3d\nfloat32[8] dis_arr\n"
        "float32[3] angle_3d\nfloat32[4] quaternion\nfloat32[3] imu_gyro_3d\nfloat32[3] imu_acc_3d\n"
    ),
}
#: The driver's message types that carry ranges, and the frame each one copies.
NLINK_RANGE_TYPES: dict[str, FrameType] = {
    f"{_PKG}/LinktrackNodeframe2": FrameType.NODE_FRAME2,
    f"{_PKG}/LinktrackNodeframe3": FrameType.NODE_FRAME3,
    f"{_PKG}/LinktrackAnchorframe0": FrameType.ANCHOR_FRAME0,
    f"{_PKG}/LinktrackTagframe0": FrameType.TAG_FRAME0,
}


#: ``tf2_msgs/TFMessage``, which rosbags' ROS 1 store lacks (its layout is the same in ROS 1 and ROS 2).
TF_DEFINITION = ("tf2_msgs/msg/TFMessage", "geometry_msgs/TransformStamped[] transforms\n")


@functools.cache
def _parsed() -> dict[str, Any]:
    """The definitions parsed once per process (rosbags' parser takes ~50 ms for them)."""
    from rosbags.typesys import get_types_from_msg

    types: dict[str, Any] = {}
    for name, text in (*MSG_DEFINITIONS.items(), TF_DEFINITION):
        types.update(get_types_from_msg(text, name))
    return types


def register_nlink(store: Any) -> None:
    """Add the driver's types (and TFMessage) to a rosbags typestore (a no-op for those it already has)."""
    store.register({k: v for k, v in _parsed().items() if k not in store.fielddefs})


def nlink_frames(
    messages: Sequence[tuple[str, Any]], arrival_s: np.ndarray[Any, Any], *, module_clock: bool
) -> RangingFrames:
    """The ranging columns of deserialised driver messages, in the order given.

    Parameters
    ----------
    messages : sequence of (msgtype, message)
        Messages of :data:`NLINK_RANGE_TYPES` types.
    arrival_s : (n,) float64, s
        Their receive times.
    module_clock : bool
        Time rows by the message's ``local_time`` (the module clock, ms) instead of the receive time.
    """
    n = len(messages)
    ftype = np.zeros(n, np.int64)
    local = np.full(n, -1, np.int64)
    anchor_frame: list[int] = []
    anchor_dis: list[np.ndarray[Any, Any]] = []
    anchor_ids: list[np.ndarray[Any, Any]] = []
    tag_frame: list[int] = []
    tag_id: list[int] = []
    tag_dis: list[np.ndarray[Any, Any]] = []
    blocks: list[tuple[int, int, int, int, float, float, float]] = []
    for k, (msgtype, msg) in enumerate(messages):
        code = NLINK_RANGE_TYPES[msgtype]
        ftype[k] = code
        if module_clock:
            local[k] = int(msg.local_time)
        if code is FrameType.ANCHOR_FRAME0:
            if len(msg.nodes) > ANCHOR_BLOCKS:
                raise DatasetError(
                    f"{msgtype} message {k} lists {len(msg.nodes)} tags; an ANCHOR_FRAME0 holds "
                    f"{ANCHOR_BLOCKS}"
                )
            dis = np.zeros((ANCHOR_BLOCKS, 8), np.uint16)
            ids = np.full(ANCHOR_BLOCKS, INVALID_ID, np.uint8)
            for b, tag in enumerate(msg.nodes):
                # The driver divides the frame's centimetres by 100: the nearest whole cm is the wire value.
                dis[b] = np.clip(np.rint(np.asarray(tag.dis_arr, np.float64) * 100.0), 0, 65535)
                ids[b] = int(tag.id)
            anchor_frame.append(k)
            anchor_dis.append(dis)
            anchor_ids.append(ids)
        elif code is FrameType.TAG_FRAME0:
            tag_frame.append(k)
            tag_id.append(int(msg.id))
            tag_dis.append(np.asarray(msg.dis_arr, np.float64))
        else:
            for node in msg.nodes:
                blocks.append(
                    (k, int(msg.id), int(node.role), int(node.id), node.dis, node.fp_rssi, node.rx_rssi)
                )
    columns: dict[str, Any] = {
        "frame_index": np.arange(n, dtype=np.int64),
        "frame_type": ftype,
        "offset": np.full(n, -1, np.int64),
        "local_time_ms": local,
        "arrival_s": np.asarray(arrival_s, np.float64),
        "anchor_frame": np.asarray(anchor_frame, np.int64),
        "anchor_dis_cm": np.asarray(anchor_dis, np.uint16).reshape(-1, ANCHOR_BLOCKS, 8),
        "anchor_block_id": np.asarray(anchor_ids, np.uint8).reshape(-1, ANCHOR_BLOCKS),
        "tag_frame": np.asarray(tag_frame, np.int64),
        "tag_id": np.asarray(tag_id, np.int64),
        "tag_dis_m": np.asarray(tag_dis, np.float64).reshape(-1, 8),
    }
    cols = np.asarray(blocks, dtype=np.float64).reshape(-1, 7)
    for i, name in enumerate(("block_frame", "block_own_id", "block_role", "block_id")):
        columns[name] = cols[:, i].astype(np.int64)
    for i, name in enumerate(("block_dis_m", "block_fp_rssi_db", "block_rx_rssi_db"), start=4):
        columns[name] = cols[:, i].copy()
    return RangingFrames(**columns)
