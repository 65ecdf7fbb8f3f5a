"""Type stub of the lazily loaded package (its names load on first use; see ``__init__.py``)."""

from .config import DEFAULT_COOP_WINDOW_S, EstimatorConfig, TrackMode
from .estimate import Estimator
from .mavlink import MavlinkMessage, MavlinkSink
from .pipeline import Pipeline, PipelineStats, RunSummary, run_live
from .ranges import FrameRanges, anchors_from_setting, frame_ranges
from .records import FixBatch, LinkState, LinkStatus, StageTiming, TagFix, read_fixes
from .sinks import NdjsonSink, Sink, TerminalTable, UdpJsonSink
from .sources import Chunk, ReplayLink, SerialLink, open_source

__all__ = [
    "DEFAULT_COOP_WINDOW_S",
    "Chunk",
    "Estimator",
    "EstimatorConfig",
    "FixBatch",
    "FrameRanges",
    "LinkState",
    "LinkStatus",
    "MavlinkMessage",
    "MavlinkSink",
    "NdjsonSink",
    "Pipeline",
    "PipelineStats",
    "ReplayLink",
    "RunSummary",
    "SerialLink",
    "Sink",
    "StageTiming",
    "TagFix",
    "TerminalTable",
    "TrackMode",
    "UdpJsonSink",
    "anchors_from_setting",
    "frame_ranges",
    "open_source",
    "read_fixes",
    "run_live",
]
