"""uwbswarm.live: real-time positioning from a LinkTrack stream, and its outputs.

bytes (serial port, pseudo-terminal, ``replay:capture.bin``: :mod:`~uwbswarm.live.sources`) -> frames
(:class:`~uwbswarm.protocol.StreamDecoder`) -> ranges (:mod:`~uwbswarm.live.ranges`) -> fixes (batched robust
solve, or with ``coop`` the joint cluster solve over the tags heard within a short window, to start each
track, then one constant-velocity EKF per UAV: :mod:`~uwbswarm.live.estimate`,
:mod:`~uwbswarm.tracking.bank`) -> sinks (terminal table, newline-delimited JSON on a stream or UDP:
:mod:`~uwbswarm.live.sinks`; MAVLink: :mod:`~uwbswarm.live.mavlink`; the web view:
:mod:`~uwbswarm.live.server`). :class:`Pipeline` does one chunk at a time; :func:`run_live` is the loop.

The web view (:class:`~uwbswarm.live.server.WebView`) is imported on demand, since it pulls in the web stack.
"""

from __future__ import annotations

from uwbswarm.live.estimate import DEFAULT_COOP_WINDOW_S, Estimator, EstimatorConfig, TrackMode
from uwbswarm.live.mavlink import MavlinkMessage, MavlinkSink
from uwbswarm.live.pipeline import Pipeline, PipelineStats, RunSummary, run_live
from uwbswarm.live.ranges import FrameRanges, anchors_from_setting, frame_ranges
from uwbswarm.live.records import FixBatch, LinkState, LinkStatus, StageTiming, TagFix, read_fixes
from uwbswarm.live.sinks import NdjsonSink, Sink, TerminalTable, UdpJsonSink
from uwbswarm.live.sources import Chunk, ReplayLink, SerialLink, open_source
from uwbswarm.tracking.bank import TrackBank, TrackStep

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
    "TrackBank",
    "TrackMode",
    "TrackStep",
    "UdpJsonSink",
    "anchors_from_setting",
    "frame_ranges",
    "open_source",
    "read_fixes",
    "run_live",
]
