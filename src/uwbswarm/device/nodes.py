"""Which tags and anchors a decoded frame mentions (for the recorder's live summary).

* ANCHOR_FRAME0: the tags are the ids of its valid blocks (vendor view); the anchors are the indices
  A0..A7 for which some valid block has a distance (0 on the wire means none).
* TAG_FRAME0: the frame's own id is a tag; anchors are the indices with a non-zero distance.
* NODE frames: the sending node and every block count by their role byte (TAG or ANCHOR); blocks of other
  roles (consoles, DR-mode node numbers) are not counted.
"""

from __future__ import annotations

from uwbswarm.protocol.linktrack import AnchorFrame0, TagFrame0
from uwbswarm.protocol.wire import Role

__all__ = ["nodes_seen"]


def nodes_seen(frame: object) -> tuple[set[int], set[int]]:
    """Return ``(tag_ids, anchor_ids)`` named by ``frame`` (empty sets for frames without ranging)."""
    tags: set[int] = set()
    anchors: set[int] = set()
    if isinstance(frame, AnchorFrame0):
        for block in frame.valid_tags():
            tags.add(block.id)
            anchors.update(j for j, d in enumerate(block.dis_m) if d > 0.0)
        return tags, anchors
    if isinstance(frame, TagFrame0):
        tags.add(frame.id)
        anchors.update(j for j, d in enumerate(frame.dis_m) if d > 0.0)
        return tags, anchors
    members: list[object] = [frame, *getattr(frame, "nodes", ())]
    for member in members:
        role, ident = getattr(member, "role", None), getattr(member, "id", None)
        if not isinstance(ident, int):
            continue
        if role == Role.TAG:
            tags.add(ident)
        elif role == Role.ANCHOR:
            anchors.add(ident)
    return tags, anchors
