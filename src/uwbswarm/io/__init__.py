"""Dataset and table I/O: the Zhang 2025 Data_set layout and tidy range tables."""

from __future__ import annotations

from uwbswarm.io.tables import (
    Anchors,
    InterRangeTable,
    RangeTable,
    TruthTable,
    read_anchors,
    read_table,
    write_anchors,
    write_table,
)

__all__ = [
    "Anchors",
    "InterRangeTable",
    "RangeTable",
    "TruthTable",
    "read_anchors",
    "read_table",
    "write_anchors",
    "write_table",
]
