"""The tidy range table from decoded frame objects (the stream decoder's output), for every ranging frame.

:func:`ranges_from_frames` gives the same rows and columns as :func:`uwbswarm.protocol.bulk.ranges_frame`
for ANCHOR_FRAME0, NODE_FRAME2 and NODE_FRAME3, and also covers TAG_FRAME0 (the tag's distances to A0..A7),
NODE_FRAME4 (tag blocks of an anchor's frame), NODE_FRAME5 and AOA_NODE_FRAME0. Frames without ranges
(settings, data transfer, errors) are counted in ``frame_index`` but give no rows.

=============================  =============================  ==================  ===========
frame                          tag_id                         anchor_id           rssi
=============================  =============================  ==================  ===========
ANCHOR_FRAME0 vendor view      block id (blocks id != 0xFF)   0..7 (A0..A7)       no
ANCHOR_FRAME0 positional view  block index k                  0..7                no
TAG_FRAME0                     frame id                       0..7                no
NODE_FRAME2/3/5, AOA           frame id (outputting node)     block id            yes
NODE_FRAME4                    tag block's tag_id             anchor entry id     no
=============================  =============================  ==================  ===========

Wire zeros (no distance) in ANCHOR_FRAME0 and TAG_FRAME0 are left out.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from uwbswarm.errors import FrameError
from uwbswarm.protocol.bulk import RANGE_COLUMNS, RSSI_COLUMNS, View
from uwbswarm.protocol.frames import Frame
from uwbswarm.protocol.linktrack import INVALID_ID, AnchorFrame0, TagFrame0
from uwbswarm.protocol.node import NodeFrame2, NodeFrame3
from uwbswarm.protocol.node_ext import AoaNodeFrame0, NodeFrame4, NodeFrame5

__all__ = ["ranges_from_frames"]

_RSSI_TYPES = (NodeFrame2, NodeFrame3, NodeFrame5, AoaNodeFrame0)


def _clock(frames: Sequence[Frame]) -> dict[int, float]:
    """time_s per frame index, per frame class: system_time unless it is 0 in every frame of the class."""
    out: dict[int, float] = {}
    by_class: dict[type, list[tuple[int, int, int]]] = {}
    for i, f in enumerate(frames):
        sys_ms = getattr(f, "system_time_ms", None)
        loc_ms = getattr(f, "local_time_ms", None)
        if sys_ms is not None and loc_ms is not None:
            by_class.setdefault(type(f), []).append((i, sys_ms, loc_ms))
    for rows in by_class.values():
        use_system = any(s for _, s, _ in rows)
        out.update({i: (s if use_system else loc) / 1000.0 for i, s, loc in rows})
    return out


def ranges_from_frames(
    frames: Sequence[Frame], offsets: Sequence[int] | None = None, view: View | str = View.VENDOR
) -> pd.DataFrame:
    """The tidy range table of a list of decoded frames.

    Parameters
    ----------
    frames : sequence of Frame
        In stream order, as :class:`~uwbswarm.protocol.stream.StreamDecoder` returns them.
    offsets : sequence of int, optional
        Byte offset of each frame (``feed_with_offsets``); default -1.
    view : View or str
        ``"vendor"`` or ``"positional"``, for ANCHOR_FRAME0.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`~uwbswarm.protocol.bulk.RANGE_COLUMNS`, plus the rssi columns when a frame with rssi
        is present; ``frame_index`` is the frame's position in ``frames``.
    """
    view = View(view)
    if offsets is not None and len(offsets) != len(frames):
        raise FrameError(f"ranges_from_frames: {len(offsets)} offsets for {len(frames)} frames")
    offs = list(offsets) if offsets is not None else [-1] * len(frames)
    clock = _clock(frames)
    rows: list[tuple[int, int, str, float, int, int, float, float, float]] = []
    nan = float("nan")
    has_rssi = False
    for i, f in enumerate(frames):
        t = clock.get(i, nan)
        name = f.FRAME_TYPE.name
        if isinstance(f, AnchorFrame0):
            for k, b in enumerate(f.blocks):
                if view is View.VENDOR and b.id == INVALID_ID:
                    continue
                tag = b.id if view is View.VENDOR else k
                rows += [
                    (i, offs[i], name, t, tag, j, d, nan, nan) for j, d in enumerate(b.dis_m) if d != 0.0
                ]
        elif isinstance(f, TagFrame0):
            rows += [(i, offs[i], name, t, f.id, j, d, nan, nan) for j, d in enumerate(f.dis_m) if d != 0.0]
        elif isinstance(f, _RSSI_TYPES):
            has_rssi = True
            rows += [(i, offs[i], name, t, f.id, n.id, n.dis_m, n.fp_rssi_db, n.rx_rssi_db) for n in f.nodes]
        elif isinstance(f, NodeFrame4):
            for tr in f.tags:
                rows += [(i, offs[i], name, t, tr.tag_id, a.id, a.dis_m, nan, nan) for a in tr.anchors]
    columns = [*RANGE_COLUMNS, *RSSI_COLUMNS]
    table = pd.DataFrame.from_records(rows, columns=columns)
    if not rows:
        table = table.astype({c: np.float64 for c in ("time_s", "range_m", *RSSI_COLUMNS)})
        table = table.astype({c: np.int64 for c in ("frame_index", "offset", "tag_id", "anchor_id")})
    table = table.sort_values(["frame_index", "tag_id", "anchor_id"], kind="stable", ignore_index=True)
    if not has_rssi:
        table = table.drop(columns=list(RSSI_COLUMNS))
    table["frame_type"] = table["frame_type"].astype("category")
    return table
