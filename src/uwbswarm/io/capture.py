"""NLink captures to range tables in the range contract: the library side of ``uwbswarm decode``.

:func:`decode_capture` reads a capture (a raw ``.bin`` as ``uwbswarm record`` writes it, or a Zhang 2025 hex
``.mat``), runs the stream decoder over it (which gives the counters: frames by type, skipped bytes, failed
checks, a truncated tail) and turns the frames into rows with
:func:`~uwbswarm.protocol.ranges.ranges_from_frames`, the one place where frames become ranges. The tables:

===========  ====================================================================================
table        columns, in this order
===========  ====================================================================================
ranges       ``t`` (s), ``tag_id``, ``anchor_id``, ``range_m`` (m), [``channel``],
             [``fp_rssi_db``, ``rx_rssi_db``] (dB), ``frame_index``, ``frame_type``, ``offset``
inter-node   ``t``, ``node_a``, ``node_b``, ``range_m``, then the same optional and provenance columns
===========  ====================================================================================

``channel`` is there when the caller names it (the wire does not carry it; the dataset names it in its file
names, ``..._ch2.mat``); the rssi columns when some frame carries signal levels (NODE_FRAME2/3/5, AOA).
``t``, the ids and the views are those of :mod:`uwbswarm.protocol.ranges`: ``t`` is the frame's local clock
and ANCHOR_FRAME0 and TAG_FRAME0 anchors are 1..8 (A0..A7).

The ANCHOR_FRAME0 view follows the capture unless one is asked for
(:func:`~uwbswarm.protocol.view.default_view`):

- a Zhang 2025 hex ``.mat`` capture is read in the **positional** view (block k is tag k + 1, the numbering
  of the dataset's tables): its frames were assembled, their id bytes hold only 0 and 1 for seven UAVs, and a
  block with id 0xFF may carry UAV6's real distances, so the vendor view would merge the UAVs onto tags 0/1;
- a raw ``.bin`` capture (a device's own bytes, as ``uwbswarm record`` writes them) is read in the **vendor**
  view (blocks with id byte 0xFF left out, tag = the id byte): a LinkTrack marks a tag it did not hear with
  0xFF and may leave its last distances in the block (the dataset's raw range-test streams do, and the
  vendor's example frame has random bytes there), which the positional view would take for measurements.
  The id byte is the tag module's own id, the one its TAG and NODE frames carry. (The dataset's range-test
  captures are raw streams stored as hex; read positionally, as the authors read them, the rare frame whose
  block 0 is marked 0xFF gives its stale distance as a range.)
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd

from uwbswarm.errors import ConfigError, FrameError
from uwbswarm.io.mat import corrupted_mat_error
from uwbswarm.protocol.capture import check_frame_share, read_capture
from uwbswarm.protocol.frames import Frame
from uwbswarm.protocol.ranges import AnchorRanges, InterRanges, Ranges, RangingFrames, ranges_from_frames
from uwbswarm.protocol.stream import StreamDecoder, StreamStats
from uwbswarm.protocol.view import View, default_view
from uwbswarm.protocol.wire import FrameType

__all__ = ["DecodeResult", "decode_capture", "inter_path", "range_tables"]

_CHUNK = 64 * 1024

#: Wraps the loop over the capture's chunks (``range`` of chunk starts), e.g. with a progress bar.
ChunkLoop = Callable[[range], Iterable[int]]


@dataclass(frozen=True, slots=True)
class DecodeResult:
    """A decoded capture: its size, the stream decoder's counters and the two range tables.

    Attributes
    ----------
    path : Path
    size_bytes : int
    stats : StreamStats
        Frames by type, bytes skipped, failed checks, bad lengths, truncated tail.
    view : View
        The ANCHOR_FRAME0 view used.
    ranges : DataFrame
        The anchor range table (module notes for the columns).
    inter : DataFrame
        The inter-node range table, empty (with its columns) when the capture has none.
    """

    path: Path
    size_bytes: int
    stats: StreamStats
    view: View
    ranges: pd.DataFrame
    inter: pd.DataFrame


def _frame_types(codes: npt.NDArray[np.int64]) -> pd.Categorical:
    """FrameType values -> a categorical of their names (what CSV and Parquet readers show)."""
    values, inverse = np.unique(codes, return_inverse=True)
    names = [FrameType(int(v)).name for v in values]
    return pd.Categorical.from_codes(inverse.reshape(-1), categories=names)


def _table(
    ids: dict[str, npt.NDArray[np.int64]], part: AnchorRanges | InterRanges, rssi: bool, channel: int | None
) -> pd.DataFrame:
    cols: dict[str, object] = {"t": part.t, **ids, "range_m": part.range_m}
    if channel is not None:
        cols["channel"] = np.full(len(part), channel, dtype=np.int64)
    if rssi:
        cols["fp_rssi_db"] = part.fp_rssi_db
        cols["rx_rssi_db"] = part.rx_rssi_db
    cols["frame_index"] = part.frame_index
    cols["frame_type"] = _frame_types(part.frame_type)
    cols["offset"] = part.offset
    return pd.DataFrame(cols)


def range_tables(ranges: Ranges, channel: int | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The anchor and inter-node range tables of :func:`~uwbswarm.protocol.ranges.ranges_from_frames` rows.

    Parameters
    ----------
    ranges : Ranges
    channel : int, optional
        The LinkTrack channel the capture was made on: adds a ``channel`` column.

    Returns
    -------
    ranges, inter : DataFrame
        Columns as in the module notes; ``frame_type`` is a categorical of frame type names.
    """
    a, i = ranges.anchor, ranges.inter
    return (
        _table({"tag_id": a.tag_id, "anchor_id": a.anchor_id}, a, ranges.rssi, channel),
        _table({"node_a": i.node_a, "node_b": i.node_b}, i, ranges.rssi, channel),
    )


def inter_path(output: str | Path) -> Path:
    """Where ``decode -o OUTPUT`` writes the inter-node table: ``r.csv`` -> ``r.inter.csv``."""
    output = Path(output)
    return output.with_name(f"{output.stem}.inter{output.suffix}")


def decode_capture(
    path: str | Path,
    view: View | str | None = None,
    variable: str | None = None,
    channel: int | None = None,
    chunk_loop: ChunkLoop | None = None,
) -> DecodeResult:
    """Read a capture file, stream-decode it and build its range tables.

    Parameters
    ----------
    path : str or Path
        A raw capture (any suffix but ``.mat``) or a MATLAB hex char capture (``.mat``).
    view : View or str, optional
        ANCHOR_FRAME0 view, ``"positional"`` or ``"vendor"``; default by the kind of capture (module notes).
    variable : str, optional
        The ``.mat`` variable holding the hex capture (default: the one named ``data_hex...``).
    channel : int, optional
        Adds a ``channel`` column with this value.
    chunk_loop : callable, optional
        Wraps the iteration over the 64 KiB chunk starts (the CLI's progress bar).

    Returns
    -------
    DecodeResult

    Raises
    ------
    DatasetError
        The file is missing or unreadable, or the ``.mat`` variable is missing or not hex text.
    FrameError
        The capture holds no complete NLink frame (empty, garbage, or cut before the first frame ended).
    ConfigError
        ``view`` is not a view word, or ``channel`` is negative.
    """
    view = default_view(path) if view is None else View.parse(view)
    if channel is not None and channel < 0:
        raise ConfigError(f"channel {channel}; expected a LinkTrack channel number >= 0")
    path = Path(path)
    try:
        data = read_capture(path, variable=variable)
    except zlib.error as err:  # a damaged compressed .mat: name the file and the variable
        raise corrupted_mat_error(path, err) from err
    dec = StreamDecoder()
    pairs: list[tuple[int, Frame]] = []
    whole = memoryview(data)
    starts = range(0, len(data), _CHUNK)
    for i in chunk_loop(starts) if chunk_loop is not None else starts:
        pairs += dec.feed_with_offsets(whole[i : i + _CHUNK])
    pairs += dec.flush_with_offsets()
    if not pairs:
        tail = dec.stats.truncated_tail_bytes
        cut = f"; its last {tail} bytes begin a frame that never completes" if tail else ""
        other = dec.stats.unsupported_by_type
        if other:
            names = ", ".join(f"{k} {v}" for k, v in sorted(other.items()))
            cut += f"; it holds frames of other Nooploop products, which uwbswarm does not decode: {names}"
        raise FrameError(f"{path}: no complete NLink frame in {len(data)} bytes{cut}")
    check_frame_share(str(path), len(data), dec.stats.frame_bytes, len(pairs))
    frames = RangingFrames.from_frames([f for _, f in pairs], [o for o, _ in pairs])
    ranges, inter = range_tables(ranges_from_frames(frames, view), channel)
    return DecodeResult(path, len(data), dec.stats, view, ranges, inter)
