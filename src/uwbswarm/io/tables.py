"""Tidy tables: the range contract, anchors, inter-node ranges, truth and estimates, as CSV or Parquet.

These are the formats every stage of uwbswarm exchanges with the outside world. The **range table** is the
one contract between every source (decoder, recorder, live, dataset converter, simulator, bags) and every
estimator:

==================  ====================================================================================
table               columns (units)
==================  ====================================================================================
ranges              ``t`` (float, s) and/or ``epoch`` (int, a synchronous snapshot), ``tag_id``,
                    ``anchor_id`` (int), ``range_m`` (m); optional ``channel`` (int), ``fp_rssi_db``,
                    ``rx_rssi_db`` (dB), ``height`` (m, a known tag height for 2-D solves), a grouping
                    column ``run``, and any provenance columns (``frame_index``, ``source``, ...)
inter-node ranges   the same with ``node_a``, ``node_b`` instead of ``tag_id``, ``anchor_id`` (tag-tag,
                    anchor-tag or anchor-anchor; the former names ``tag_a``, ``tag_b`` are read too)
anchors             ``anchor_id``, ``x``, ``y``, ``z`` (m)
truth               ``epoch`` or ``t``, ``tag_id``, ``x``, ``y``, ``z`` (m)
estimates           see :mod:`uwbswarm.estimate`
==================  ====================================================================================

Ids are those of the data: 1-based as in the Zhang tables (anchor A_k of an ANCHOR_FRAME0 is anchor_id
k+1, its block k tag_id k+1); NODE frames keep the modules' own ids. With both ``t`` and ``epoch``, the
epoch groups a snapshot and ``t`` gives each range's time. Rules that every reader applies (and names the
file, column and value when they fail): id and epoch columns hold whole numbers; times are finite; rows
are sorted by their key (stably); a (key, tag, anchor[, channel]) measured twice with different ranges is
an error, and exact repeats are merged and counted. A missing, infinite, zero or negative range stays in
the table (it is counted and never used).

A file's format follows its suffix: ``.csv`` or ``.parquet`` (Parquet through pyarrow). pandas is imported
by the functions that use it, after the file is opened: a command is ready to read its input before the
second or so that importing pandas takes (issue 17).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray, IntArray
from uwbswarm.errors import DatasetError
from uwbswarm.io.estimates import check_output
from uwbswarm.io.outputs import write_atomic

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "GROUP_COLUMNS",
    "MAX_COORDINATE_M",
    "MAX_LINK_PERIOD_S",
    "Anchors",
    "InterRangeTable",
    "RangeTable",
    "TruthTable",
    "check_link_period",
    "read_anchors",
    "read_table",
    "time_column",
    "write_anchors",
    "write_table",
]

_TIME_COLUMNS = ("epoch", "t")
#: Largest anchor coordinate accepted, m: a local frame spans far less than the Earth's radius (6.4e6 m).
MAX_COORDINATE_M = 1e7
#: Names of a grouping column (several runs in one table): solved one group at a time, never merged.
GROUP_COLUMNS = ("run",)
#: A median time between a link's ranges longer than this (s) is a unit slip of ``t`` (milliseconds,
#: microseconds or nanoseconds read as seconds: a 30 Hz link's ranges 33 "s" apart in ms), not a radio: UWB
#: two-way ranging runs at 1 Hz or faster (LinkTrack 1-200 Hz), so 10 s is ten times the slowest. It catches
#: microseconds and nanoseconds at any rate and milliseconds on links of 100 Hz or slower (faster ones read
#: 5-10 "s" apart in ms, which some slow recording could be too).
MAX_LINK_PERIOD_S = 10.0


def check_link_period(period: float | None, where: str, stated: str) -> None:
    """A :class:`DatasetError` naming ``where`` when a link's median period ``period`` (s) exceeds
    :data:`MAX_LINK_PERIOD_S`: the table's times are in a unit finer than seconds. ``stated`` names the
    options by which a user states the timing of a run that slow (the caller then skips the check)."""
    if period is not None and period > MAX_LINK_PERIOD_S:
        raise DatasetError(
            f"{where}: column 't': a link's ranges lie a median {period:.4g} s apart, a rate of "
            f"{1.0 / period:.3g} Hz no UWB radio ranges at (t in ms, us or ns, not seconds?): state t in "
            f"seconds, or give {stated} for a run this slow"
        )


#: Table formats :func:`read_table` reads, by suffix (``.csv.gz`` and ``.tsv.gz`` too).
TABLE_SUFFIXES = (".csv", ".tsv", ".parquet", ".ndjson")


def read_table(path: str | Path) -> pd.DataFrame:
    """Read a CSV, TSV, Parquet or NDJSON file into a DataFrame, by suffix; errors name the path. NDJSON is
    an estimate table as ``solve`` or ``live`` write it (:func:`uwbswarm.io.estimates.read_ndjson`).

    Text tables as spreadsheets and scripts write them are read as they are: gzip-compressed (``.csv.gz``),
    tab- or semicolon-separated under a ``.csv`` name (found from a header that would otherwise be one
    column), with spaces around the names and after the separators, and with ``#`` comment lines."""
    path = Path(path)
    suffix = path.suffix.lower()
    gz = suffix == ".gz"
    inner = path.with_suffix("").suffix.lower() if gz else suffix
    listed = ", ".join(TABLE_SUFFIXES)
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            raise DatasetError(f"{path}: a ROS 2 bag, not a table ({listed})")
        from uwbswarm.io.bagfile import bags_inside  # here: reading a table need not load the bag modules

        raise DatasetError(
            f"{path}: a folder, not a table ({listed}); a ROS 2 bag folder holds a metadata.yaml, and this "
            f"one has none{bags_inside(path)}"
        )
    if inner not in TABLE_SUFFIXES or (gz and inner not in (".csv", ".tsv")):
        raise DatasetError(f"{path}: unknown table format {path.suffix!r}; expected {listed} (or .csv.gz)")
    if not path.is_file():
        raise DatasetError(f"{path}: no such file")
    if inner == ".ndjson":
        from uwbswarm.io.estimates import read_ndjson

        return read_ndjson(path)
    try:
        if inner == ".parquet":
            with path.open("rb") as handle:  # opened before pandas loads (a command starts reading at once)
                import pandas as pd

                return pd.read_parquet(handle)
        data = path.read_bytes()
        if gz:
            import gzip

            data = gzip.decompress(data)
        data, cut = _without_cut_line(data, "\t" if inner == ".tsv" else ",")
        if cut is not None:
            # A recorder killed mid-write leaves a partial last line: every complete one is kept.
            logging.getLogger(__name__).warning(
                "%s: its last line is incomplete (cut off mid-write?) and is left out: %r", path, cut
            )
        frame = _read_text_table(data, "\t" if inner == ".tsv" else ",")
    except (OSError, ValueError, EOFError) as err:  # pandas' ParserError is a ValueError; gzip's BadGzipFile
        raise DatasetError(f"{path}: cannot read table: {err}") from err
    return frame


def _without_cut_line(data: bytes, sep: str) -> tuple[bytes, str | None]:
    """``data`` without a last line that has no line end and fewer fields than the header (a file cut off
    mid-write), and that line (None when there is none)."""
    if not data or data.endswith((b"\n", b"\r")):
        return data, None
    head, newline, last = data.rpartition(b"\n")
    if not newline:
        return data, None
    header = data.split(b"\n", 1)[0]
    used = next((s for s in (sep, "\t", ";") if s.encode() in header), sep).encode()
    if last.count(used) >= header.count(used):
        return data, None
    return head + b"\n", last.decode("utf-8", "replace")


def _read_text_table(data: bytes, sep: str) -> pd.DataFrame:
    import io

    import pandas as pd

    def read(sep: str) -> pd.DataFrame:
        frame = pd.read_csv(io.BytesIO(data), sep=sep, skipinitialspace=True, comment="#")
        frame.columns = [str(c).strip().lstrip("\ufeff").strip() for c in frame.columns]
        return frame

    frame = read(sep)
    if frame.shape[1] == 1 and sep == ",":
        head = str(frame.columns[0])
        other = next((s for s in ("\t", ";") if s in head), None)
        if other is not None:  # a tab- or semicolon-separated table under a .csv name
            frame = read(other)
    for c in frame.columns:
        if frame[c].dtype == object or pd.api.types.is_string_dtype(frame[c]):
            # Cells padded with spaces (spreadsheets, aligned text); empty cells stay empty.
            frame[c] = frame[c].map(lambda v: v.strip() if isinstance(v, str) else v)
    return frame


def write_table(frame: pd.DataFrame, path: str | Path) -> Path:
    """Write a DataFrame as CSV or Parquet, by suffix, atomically; create the parent folder.

    The table goes to a temporary file beside ``path`` that is then renamed
    (:func:`uwbswarm.io.outputs.write_atomic`): a failure leaves the previous file, or none.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".parquet"):
        raise DatasetError(f"{path}: unknown table format {path.suffix!r}; expected .csv or .parquet")
    check_output(path, (".csv", ".parquet"))
    if suffix == ".csv":
        return write_atomic(path, lambda tmp: frame.to_csv(tmp, index=False))
    return write_atomic(path, lambda tmp: frame.to_parquet(tmp, index=False))


def time_column(frame: pd.DataFrame, source: str = "table") -> str:
    """Return ``"epoch"`` or ``"t"``, whichever the table has (``epoch`` wins if both)."""
    for name in _TIME_COLUMNS:
        if name in frame.columns:
            return name
    raise DatasetError(f"{source}: no time column; expected 'epoch' or 't', found {list(frame.columns)}")


def _require(frame: pd.DataFrame, columns: tuple[str, ...], source: str) -> None:
    missing = [c for c in columns if c not in frame.columns]
    if missing:
        raise DatasetError(
            f"{source}: missing column(s) {missing}; found {list(frame.columns)}, expected {list(columns)}"
        )


def coerce_column(frame: pd.DataFrame, column: str, dtype: str, source: str) -> None:
    """Cast ``frame[column]`` to ``dtype`` in place, or raise DatasetError naming ``source``, the column, the
    row (and CSV line) and the value; integer columns must hold whole numbers (1.5 is an error, not 1)."""
    import pandas as pd

    col = frame[column]
    if dtype == "int64" and not pd.api.types.is_integer_dtype(col):
        num = pd.to_numeric(col, errors="coerce")
        bad = num.isna() | ~np.isfinite(num) | (num != np.round(num))
        if bad.any():
            row = int(np.flatnonzero(bad.to_numpy())[0])
            raise DatasetError(
                f"{source}: column {column!r} must hold whole numbers; {_row(source, row)} has "
                f"{_plain(col.iloc[row])}"
            )
        frame[column] = num.astype(np.int64)
        return
    try:
        frame[column] = col.astype(dtype)
    except (ValueError, TypeError) as err:
        bad = pd.to_numeric(col, errors="coerce").isna().to_numpy() & col.notna().to_numpy()
        if not bad.any():
            raise DatasetError(f"{source}: column {column!r} must be {dtype}: {err}") from err
        row = int(np.flatnonzero(bad)[0])
        value = col.iloc[row]
        # A decimal comma (spreadsheets in many locales) or a thousands separator: the number is there, its
        # separator is not ours.
        comma = isinstance(value, str) and pd.notna(pd.to_numeric(value.replace(",", "."), errors="coerce"))
        hint = (
            " (a decimal comma or a thousands separator? write plain numbers, a point for decimals)"
            if comma
            else ""
        )
        raise DatasetError(
            f"{source}: column {column!r} must be {dtype}; bad value {[value]} at {_row(source, row)}{hint}"
        ) from err


def _row(source: str, row: int) -> str:
    """A data row as the messages name it: its index, and in a CSV file also its line (the header is line
    1; rows are checked in the file's order; a file with blank lines, which the reader skips, puts the
    row further down)."""
    return f"row {row}" + (f" (line {row + 2})" if source.lower().endswith(".csv") else "")


def _plain(value: object) -> str:
    """A table value as a user wrote it (1.5, 7, 'x'), without NumPy's type names."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return repr(value) if isinstance(value, str) else str(value)


def _check_times(frame: pd.DataFrame, source: str) -> None:
    if "t" in frame.columns:
        t = frame["t"].to_numpy(np.float64)
        if not np.isfinite(t).all():
            row = int(np.flatnonzero(~np.isfinite(t))[0])
            raise DatasetError(
                f"{source}: column 't' must be finite seconds; {_row(source, row)} has {t[row]}"
            )


def _coerce_keys(frame: pd.DataFrame, source: str) -> None:
    """Cast whichever of ``epoch`` (int) and ``t`` (float s) the table has; at least one must be there."""
    time_column(frame, source)
    if "epoch" in frame.columns:
        coerce_column(frame, "epoch", "int64", source)
    if "t" in frame.columns:
        coerce_column(frame, "t", "float64", source)
        _check_times(frame, source)


def _dedupe(frame: pd.DataFrame, keys: list[str], source: str) -> tuple[pd.DataFrame, int]:
    """Sort by the keys (stably) and merge exact repeats; conflicting repeats are an error."""
    frame = frame.sort_values(keys, kind="stable").reset_index(drop=True)
    dup = frame.duplicated(keys, keep=False).to_numpy()
    if not dup.any():
        return frame, 0
    exact = frame.duplicated([*keys, "range_m"], keep="first")
    conflict = frame[dup & ~frame.duplicated([*keys, "range_m"], keep=False).to_numpy()]
    if len(conflict):
        first = conflict.iloc[0]
        where = ", ".join(f"{k}={_plain(first[k])}" for k in keys)
        values = frame.loc[(frame[keys] == first[keys]).all(axis=1), "range_m"].tolist()
        raise DatasetError(
            f"{source}: duplicate measurement {where} with different ranges {values} (m); "
            "keep one row per measurement"
        )
    return frame[~exact.to_numpy()].reset_index(drop=True), int(exact.sum())


@dataclass(frozen=True, slots=True)
class Anchors:
    """Anchor positions.

    Attributes
    ----------
    ids : (M,) int64
        Anchor identifiers as the data names them (e.g. 1..8 for the Zhang dataset).
    positions : (M, 3) float64, m
    covariance : (M, 3, 3) float64 or None, m²
        How well each position is known, where the table says it (the ``sigma_x, sigma_y, sigma_z`` and
        ``cov_xy, cov_xz, cov_yz`` columns ``uwbswarm calibrate`` writes): an anchor off by that much moves
        every fix as a steady bias of its links would, so the estimates' covariances carry it.
    """

    ids: IntArray
    positions: FloatArray
    covariance: FloatArray | None = None

    def __post_init__(self) -> None:
        if self.positions.ndim != 2 or self.positions.shape[1] != 3:
            raise DatasetError(f"anchors: positions have shape {self.positions.shape}; expected (M, 3)")
        if self.ids.shape != (self.positions.shape[0],):
            raise DatasetError(f"anchors: {self.ids.shape[0]} ids for {self.positions.shape[0]} positions")
        if len(np.unique(self.ids)) != len(self.ids):
            raise DatasetError(f"anchors: duplicate anchor_id in {self.ids.tolist()}")
        if self.covariance is not None and self.covariance.shape != (len(self.ids), 3, 3):
            raise DatasetError(f"anchors: covariance has shape {self.covariance.shape}; expected (M, 3, 3)")

    def to_frame(self) -> pd.DataFrame:
        """Anchors as a DataFrame with columns anchor_id, x, y, z."""
        import pandas as pd

        return pd.DataFrame(
            {
                "anchor_id": self.ids,
                "x": self.positions[:, 0],
                "y": self.positions[:, 1],
                "z": self.positions[:, 2],
            }
        )

    @classmethod
    def from_frame(cls, frame: pd.DataFrame, source: str = "anchors") -> Anchors:
        """Validate a DataFrame with columns anchor_id, x, y, z (m)."""
        frame = frame.copy()
        _require(frame, ("anchor_id", "x", "y", "z"), source)
        coerce_column(frame, "anchor_id", "int64", source)
        for c in "xyz":
            coerce_column(frame, c, "float64", source)
        pos = frame[["x", "y", "z"]].to_numpy(np.float64)
        if not np.isfinite(pos).all():
            row = int(np.flatnonzero(~np.isfinite(pos).all(axis=1))[0])
            raise DatasetError(
                f"{source}: {_row(source, row)} has a non-finite coordinate {pos[row].tolist()}"
            )
        if len(pos) == 0:
            raise DatasetError(f"{source}: no anchors")
        far = np.abs(pos).max(axis=1) > MAX_COORDINATE_M
        if far.any():
            row = int(np.flatnonzero(far)[0])
            raise DatasetError(
                f"{source}: anchor_id {int(frame['anchor_id'].iloc[row])} at {pos[row].tolist()} m is beyond "
                f"{MAX_COORDINATE_M:.0e} m of the origin; coordinates are metres in a local frame"
            )
        ids = frame["anchor_id"].to_numpy(np.int64)
        _, first, count = np.unique(ids, return_index=True, return_counts=True)
        if (count > 1).any():
            dup = int(ids[first[count > 1][0]])
            rows = ", ".join(_row(source, int(r)) for r in np.flatnonzero(ids == dup))
            raise DatasetError(f"{source}: anchor_id {dup} appears more than once ({rows})")
        return cls(ids=ids, positions=pos, covariance=_anchor_covariance(frame, source))


def _anchor_covariance(frame: pd.DataFrame, source: str) -> FloatArray | None:
    """(M, 3, 3) m² from the sigma (and cov) columns of an anchors table, or None without all three sigmas;
    a sigma must be 0 or more, or empty (NaN: not stated, as for the height of a 2-D calibration), which
    counts as 0, and so does an empty covariance."""
    sigmas = [f"sigma_{c}" for c in "xyz"]
    if not set(sigmas) <= set(frame.columns):
        return None
    cov = np.zeros((len(frame), 3, 3))
    for i, name in enumerate(sigmas):
        coerce_column(frame, name, "float64", source)
        sig = frame[name].to_numpy(np.float64)
        bad = ~(np.isnan(sig) | (np.isfinite(sig) & (sig >= 0)))
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise DatasetError(
                f"{source}: {_row(source, row)}: {name} {sig[row]} is not a sigma (m, 0 or more)"
            )
        cov[:, i, i] = np.nan_to_num(sig) ** 2
    for (i, j), name in (((0, 1), "cov_xy"), ((0, 2), "cov_xz"), ((1, 2), "cov_yz")):
        if name in frame.columns:
            coerce_column(frame, name, "float64", source)
            value = frame[name].to_numpy(np.float64)
            if np.isinf(value).any():
                row = int(np.flatnonzero(np.isinf(value))[0])
                raise DatasetError(f"{source}: {_row(source, row)}: {name} {value[row]} is not finite")
            cov[:, i, j] = cov[:, j, i] = np.nan_to_num(value)
    return cov


def read_anchors(path: str | Path) -> Anchors:
    """Read anchors.csv / .parquet (anchor_id, x, y, z in metres)."""
    return Anchors.from_frame(read_table(path), source=str(path))


def write_anchors(anchors: Anchors, path: str | Path) -> Path:
    """Write anchors as a table with columns anchor_id, x, y, z."""
    return write_table(anchors.to_frame(), path)


@dataclass(frozen=True, slots=True)
class RangeTable:
    """Tidy anchor-tag ranges, the range contract: one row per (time, tag, anchor[, channel]) measurement.

    Attributes
    ----------
    frame : DataFrame
        Columns ``t`` (float64, s) and/or ``epoch`` (int64), ``tag_id`` (int64), ``anchor_id`` (int64),
        ``range_m`` (float64, m; NaN for a missing range), optional ``channel`` (int64), quality, ``height``,
        ``run`` and provenance columns; sorted by the key.
    merged : int
        Exact repeated rows that were merged when the table was read.
    """

    frame: pd.DataFrame
    merged: int = 0

    @classmethod
    def from_frame(cls, frame: pd.DataFrame, source: str = "ranges") -> RangeTable:
        """Validate columns and dtypes; raise :class:`DatasetError` naming the column and a bad value."""
        frame = frame.copy()
        _coerce_keys(frame, source)
        _require(frame, ("tag_id", "anchor_id", "range_m"), source)
        for c in ("tag_id", "anchor_id"):
            coerce_column(frame, c, "int64", source)
        coerce_column(frame, "range_m", "float64", source)
        for c in ("channel",):
            if c in frame.columns:
                coerce_column(frame, c, "int64", source)
        for c in ("fp_rssi_db", "rx_rssi_db", "height"):
            if c in frame.columns:
                coerce_column(frame, c, "float64", source)
        keys = [c for c in ("run", "epoch", "t") if c in frame.columns] + ["tag_id", "anchor_id"]
        keys += ["channel"] if "channel" in frame.columns else []
        frame, merged = _dedupe(frame, keys, source)
        return cls(frame=frame, merged=merged)

    @classmethod
    def read(cls, path: str | Path) -> RangeTable:
        """Read ranges.csv / .parquet."""
        return cls.from_frame(read_table(path), source=str(path))

    def write(self, path: str | Path) -> Path:
        """Write as CSV or Parquet, by suffix."""
        return write_table(self.frame, path)

    @property
    def time_column(self) -> str:
        """The key: ``"epoch"`` when the table has one (snapshots), else ``"t"``."""
        return time_column(self.frame)

    @property
    def has_times(self) -> bool:
        """Whether each range has its own time (a ``t`` column)."""
        return "t" in self.frame.columns

    @property
    def channels(self) -> list[int]:
        """Sorted channel numbers present (empty if the table has no channel column)."""
        if "channel" not in self.frame.columns:
            return []
        return sorted(int(c) for c in self.frame["channel"].unique())

    def to_array(
        self,
        anchor_ids: npt.ArrayLike,
        tag_ids: npt.ArrayLike | None = None,
        channel: int | None = None,
    ) -> tuple[npt.NDArray[np.generic], IntArray, FloatArray]:
        """Pivot to a dense range array.

        Parameters
        ----------
        anchor_ids : (M,) int
            Anchor order of the last axis (as in :class:`Anchors.ids`). Rows with other anchors are ignored.
        tag_ids : (K,) int, optional
            Tag order; default the sorted tags present.
        channel : int, optional
            Keep only this channel. Required when the table holds several channels.

        Returns
        -------
        times : (N,)
            The sorted epochs or times.
        tag_ids : (K,) int64
        ranges : (N, K, M) float64, m
            NaN where no range came. If a (time, tag, anchor) appears twice the last row wins.
        """
        frame = self.frame
        if channel is not None:
            if "channel" not in frame.columns:
                raise DatasetError(f"ranges: channel {channel} asked for but the table has no channel column")
            frame = frame[frame["channel"] == channel]
        elif len(self.channels) > 1:
            raise DatasetError(f"ranges: table holds channels {self.channels}; choose one with channel=")
        anchors = np.asarray(anchor_ids, dtype=np.int64)
        tags = (
            np.sort(frame["tag_id"].unique()).astype(np.int64)
            if tag_ids is None
            else np.asarray(tag_ids, dtype=np.int64)
        )
        tcol = self.time_column
        times = np.sort(frame[tcol].unique())
        out = np.full((len(times), len(tags), len(anchors)), np.nan)
        ti = np.searchsorted(times, frame[tcol].to_numpy())
        ki = _index_of(tags, frame["tag_id"].to_numpy(np.int64))
        mi = _index_of(anchors, frame["anchor_id"].to_numpy(np.int64))
        keep = (ki >= 0) & (mi >= 0)
        out[ti[keep], ki[keep], mi[keep]] = frame["range_m"].to_numpy(np.float64)[keep]
        return times, tags, out

    @classmethod
    def from_array(
        cls,
        times: npt.ArrayLike,
        tag_ids: npt.ArrayLike,
        anchor_ids: npt.ArrayLike,
        ranges: npt.ArrayLike,
        channel: int | None = None,
        time_name: str = "epoch",
    ) -> RangeTable:
        """Build a table from a dense (N, K, M) array; NaN entries are left out."""
        import pandas as pd

        r = np.asarray(ranges, dtype=np.float64)
        t = np.asarray(times)
        tags = np.asarray(tag_ids, dtype=np.int64)
        anchors = np.asarray(anchor_ids, dtype=np.int64)
        if r.shape != (len(t), len(tags), len(anchors)):
            raise DatasetError(
                f"ranges: array shape {r.shape} does not match (times, tags, anchors) = "
                f"({len(t)}, {len(tags)}, {len(anchors)})"
            )
        n, k, m = np.nonzero(np.isfinite(r))
        data: dict[str, npt.ArrayLike] = {time_name: t[n], "tag_id": tags[k], "anchor_id": anchors[m]}
        if channel is not None:
            data["channel"] = np.full(len(n), channel, dtype=np.int64)
        data["range_m"] = r[n, k, m]
        return cls.from_frame(pd.DataFrame(data))


def _index_of(sorted_or_not: IntArray, values: IntArray) -> IntArray:
    """Position of each value in ``sorted_or_not`` (-1 where absent)."""
    if len(sorted_or_not) == 0:
        return np.full(len(values), -1, dtype=np.int64)
    order = np.argsort(sorted_or_not, kind="stable")
    ref = sorted_or_not[order]
    pos = np.clip(np.searchsorted(ref, values), 0, len(ref) - 1)
    return np.where(ref[pos] == values, order[pos], -1).astype(np.int64)


@dataclass(frozen=True, slots=True)
class InterRangeTable:
    """Inter-node ranges: ``epoch`` and/or ``t``, ``node_a``, ``node_b``, ``range_m`` (m)[, ``channel``].

    Nodes are tags or anchors (by id); the former column names ``tag_a``, ``tag_b`` are read as
    ``node_a``, ``node_b``.
    """

    frame: pd.DataFrame
    merged: int = 0

    @classmethod
    def from_frame(cls, frame: pd.DataFrame, source: str = "inter-node ranges") -> InterRangeTable:
        """Validate columns and dtypes."""
        frame = frame.copy()
        if "node_a" not in frame.columns and "tag_a" in frame.columns:
            frame = frame.rename(columns={"tag_a": "node_a", "tag_b": "node_b"})
        _coerce_keys(frame, source)
        _require(frame, ("node_a", "node_b", "range_m"), source)
        for c in ("node_a", "node_b"):
            coerce_column(frame, c, "int64", source)
        coerce_column(frame, "range_m", "float64", source)
        if "channel" in frame.columns:
            coerce_column(frame, "channel", "int64", source)
        same = frame["node_a"].to_numpy() == frame["node_b"].to_numpy()
        if same.any():
            row = int(np.flatnonzero(same)[0])
            raise DatasetError(
                f"{source}: {_row(source, row)} ranges node {frame['node_a'].iloc[row]} to itself"
            )
        keys = [c for c in ("run", "epoch", "t") if c in frame.columns] + ["node_a", "node_b"]
        keys += ["channel"] if "channel" in frame.columns else []
        frame, merged = _dedupe(frame, keys, source)
        return cls(frame=frame, merged=merged)

    @classmethod
    def read(cls, path: str | Path) -> InterRangeTable:
        """Read inter.csv / .parquet."""
        return cls.from_frame(read_table(path), source=str(path))

    def write(self, path: str | Path) -> Path:
        """Write as CSV or Parquet, by suffix."""
        return write_table(self.frame, path)

    def to_array(self, times: npt.ArrayLike, tag_ids: npt.ArrayLike) -> FloatArray:
        """Dense symmetric (N, K, K) array in the given time and tag order; NaN where missing."""
        t = np.asarray(times)
        tags = np.asarray(tag_ids, dtype=np.int64)
        tcol = time_column(self.frame)
        out = np.full((len(t), len(tags), len(tags)), np.nan)
        f = self.frame
        ti = np.searchsorted(t, f[tcol].to_numpy())
        ti_ok = (ti < len(t)) & (t[np.clip(ti, 0, len(t) - 1)] == f[tcol].to_numpy()) if len(t) else ti < 0
        a = _index_of(tags, f["node_a"].to_numpy(np.int64))
        b = _index_of(tags, f["node_b"].to_numpy(np.int64))
        keep = ti_ok & (a >= 0) & (b >= 0)
        r = f["range_m"].to_numpy(np.float64)[keep]
        out[ti[keep], a[keep], b[keep]] = r
        out[ti[keep], b[keep], a[keep]] = r
        return out


@dataclass(frozen=True, slots=True)
class TruthTable:
    """True (or planned) positions: columns ``epoch`` or ``t``, ``tag_id``, ``x``, ``y``, ``z`` (m); or, with
    no time column, one place per tag (nodes at rest: surveyed or mean mocap positions), which
    :func:`uwbswarm.analysis.evaluate.evaluate_fixes` takes as the truth at every estimate's time."""

    frame: pd.DataFrame

    @classmethod
    def from_frame(cls, frame: pd.DataFrame, source: str = "truth") -> TruthTable:
        """Validate columns and dtypes."""
        frame = frame.copy()
        if "tag_id" not in frame.columns:
            # Said before the time column: a truth needs none (one place per tag at rest), so "no time
            # column" named the wrong thing for an anchors table given as the truth.
            looks = (
                " (anchor_id, x, y, z: it looks like an anchors table)"
                if "anchor_id" in frame.columns
                else ""
            )
            raise DatasetError(
                f"{source}: no tag_id column{looks}; a truth table has tag_id, x, y, z (m), with epoch or t "
                f"for a path or without for one place per tag at rest; found {list(frame.columns)}"
            )
        if any(c in frame.columns for c in _TIME_COLUMNS):
            _coerce_keys(frame, source)
        _require(frame, ("tag_id", "x", "y", "z"), source)
        coerce_column(frame, "tag_id", "int64", source)
        for c in "xyz":
            coerce_column(frame, c, "float64", source)
        return cls(frame=frame.reset_index(drop=True))

    @classmethod
    def read(cls, path: str | Path) -> TruthTable:
        """Read truth.csv / .parquet."""
        return cls.from_frame(read_table(path), source=str(path))

    def write(self, path: str | Path) -> Path:
        """Write as CSV or Parquet, by suffix."""
        return write_table(self.frame, path)

    def to_array(self, times: npt.ArrayLike, tag_ids: npt.ArrayLike) -> FloatArray:
        """Dense (N, K, 3) positions in the given time and tag order; NaN where missing."""
        t = np.asarray(times)
        tags = np.asarray(tag_ids, dtype=np.int64)
        tcol = time_column(self.frame)
        f = self.frame
        out = np.full((len(t), len(tags), 3), np.nan)
        ti = np.searchsorted(t, f[tcol].to_numpy())
        ti_ok = (ti < len(t)) & (t[np.clip(ti, 0, len(t) - 1)] == f[tcol].to_numpy()) if len(t) else ti < 0
        k = _index_of(tags, f["tag_id"].to_numpy(np.int64))
        keep = ti_ok & (k >= 0)
        out[ti[keep], k[keep]] = f[["x", "y", "z"]].to_numpy(np.float64)[keep]
        return out
