"""What the live cooperative solve remembers between frames: each tag's latest anchor ranges, each pair's
latest inter-UAV range, and each tag's last joint position (:class:`CoopMemory`)."""

from __future__ import annotations

import numpy as np

from uwbswarm.arrays import FloatArray, IntArray

__all__ = ["CoopMemory"]


class CoopMemory:
    """The latest anchor ranges of each tag and inter-UAV range of each pair, with their times (s).

    Plain dicts: a frame brings one tag (NODE frames) or a few, and the clusters are small, so a dict update
    and a graph walk over a handful of links cost less than any array bookkeeping would.
    """

    def __init__(self, n_anchors: int, window_s: float) -> None:
        self.n_anchors = n_anchors
        self.window_s = window_s
        self._ranges: dict[int, tuple[float, FloatArray]] = {}
        self._links: dict[tuple[int, int], tuple[float, float]] = {}
        self._solution: dict[int, tuple[float, FloatArray]] = {}

    def _fresh(self, t_seen: float, t: float) -> bool:
        return 0.0 <= t - t_seen <= self.window_s

    def remember(
        self, tag_ids: IntArray, ranges: FloatArray, peers: tuple[tuple[int, int, float], ...], t: float
    ) -> None:
        """Keep the frame's ranges; forget entries that fell out of the window (or lie in the future)."""
        for tag, row in zip(tag_ids.tolist(), ranges, strict=True):
            self._ranges[tag] = (t, row.copy())
        for tag, other, z in peers:
            if int(tag) != int(other) and z > 0.0:
                self._links[(int(tag), int(other))] = (t, float(z))
        self._ranges = {k: v for k, v in self._ranges.items() if self._fresh(v[0], t)}
        self._links = {k: v for k, v in self._links.items() if self._fresh(v[0], t)}

    def cluster(self, tags: list[int], t: float) -> tuple[list[int], FloatArray, FloatArray]:
        """Tags linked to ``tags`` through fresh inter-UAV ranges (with them), their (C, M) and (C, C) ranges.

        A tag with no fresh link to another fresh tag is left out; an empty list when none has one.
        """
        neighbours: dict[int, set[int]] = {}
        for (a, b), (t_seen, _z) in self._links.items():
            if self._fresh(t_seen, t) and a in self._ranges and b in self._ranges:
                neighbours.setdefault(a, set()).add(b)
                neighbours.setdefault(b, set()).add(a)
        seen: set[int] = set()
        order: list[int] = []
        for tag in tags:
            if tag in seen or tag not in neighbours:
                continue
            stack = [tag]
            seen.add(tag)
            while stack:
                node = stack.pop()
                order.append(node)
                for nb in neighbours[node]:
                    if nb not in seen:
                        seen.add(nb)
                        stack.append(nb)
        index = {tag: i for i, tag in enumerate(order)}
        ranges = np.full((len(order), self.n_anchors), np.nan)
        for tag, i in index.items():
            ranges[i] = self._ranges[tag][1]
        inter = np.full((len(order), len(order)), np.nan)
        for (a, b), (_t, z) in self._links.items():
            if a in index and b in index:
                inter[index[a], index[b]] = z
        return order, ranges, inter

    def previous(self, tag: int, t: float, max_gap_s: float) -> FloatArray:
        """The tag's last joint position if not older than ``max_gap_s``, else NaN (3,)."""
        last = self._solution.get(tag)
        if last is None or not 0.0 <= t - last[0] <= max_gap_s:
            return np.full(3, np.nan)
        return last[1]

    def remember_solution(self, tags: list[int], positions: FloatArray, t: float) -> None:
        for tag, pos in zip(tags, positions, strict=True):
            if np.isfinite(pos).all():
                self._solution[tag] = (t, pos.copy())
