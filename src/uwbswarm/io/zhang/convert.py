"""Export a Zhang dataset as tidy tables (CSV or Parquet) and TUM trajectories.

Output tree of :func:`convert_dataset` (one folder per flight)::

    DIR/<flight>/anchors.csv         anchor_id, x, y, z                     (m)
    DIR/<flight>/ranges.csv          epoch, tag_id, anchor_id, channel, range_m
    DIR/<flight>/truth.csv           epoch, tag_id, x, y, z                 (the planned points, m)
    DIR/<flight>/authors_fixes.csv   epoch, tag_id, channel, x, y, z        (the authors' fixes, m)
    DIR/<flight>/tum/planned_uav<k>.txt, fixes_ch<c>_uav<k>.txt           (timestamp = point number, s)
    DIR/static_ranging.csv           environment, los, channel, true_m, capture, frame, range_m, error_m

``epoch`` is the trajectory point (1..30), ``tag_id`` the UAV (1..7), ``anchor_id`` the anchor (1..8),
``channel`` the LinkTrack channel (2..5). Ranges that the files hold as 0 (no range) are left out of
``ranges.csv``; in ``static_ranging.csv`` every decoded frame has a row and such a range is empty (NaN). A
flight whose measurements are absent gets only ``anchors`` and ``truth``. The tree is written into a
temporary folder beside ``DIR`` and moved into place at the end (:func:`uwbswarm.io.outputs.write_folder`),
so a failed conversion leaves ``DIR`` as it was.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from uwbswarm.errors import ConfigError, DatasetError
from uwbswarm.io.outputs import check_folder_output, write_folder
from uwbswarm.io.tables import write_anchors, write_table
from uwbswarm.io.tum import write_tum_tags
from uwbswarm.io.zhang.dataset import StaticCapture, ZhangDataset
from uwbswarm.io.zhang.layout import Propagation
from uwbswarm.io.zhang.model import Flight

__all__ = ["STATIC_COLUMNS", "ConvertReport", "convert_dataset", "static_error_table"]

#: Columns of the static ranging-error table.
STATIC_COLUMNS = ("environment", "los", "channel", "true_m", "capture", "frame", "range_m", "error_m")


@dataclass(frozen=True, slots=True)
class ConvertReport:
    """What :func:`convert_dataset` wrote: every file, and the row counts."""

    output: Path
    files: tuple[Path, ...]
    range_rows: int
    static_rows: int


def static_error_table(captures: Sequence[StaticCapture]) -> pd.DataFrame:
    """One row per decoded frame of the static ranging tests.

    Returns
    -------
    DataFrame
        ``environment`` (str: Outdoor/Indoor), ``los`` (bool), ``channel``, ``true_m`` (m), ``capture``
        (1..10), ``frame`` (1-based within the capture), ``range_m`` (block 0 dis0, m; NaN where 0),
        ``error_m`` (``range_m - true_m``).
    """
    parts = []
    for cap in captures:
        n = len(cap.offsets)
        parts.append(
            pd.DataFrame(
                {
                    "environment": np.full(n, cap.site.value, dtype=object),
                    "los": np.full(n, cap.propagation is Propagation.LOS),
                    "channel": np.full(n, cap.channel, dtype=np.int64),
                    "true_m": np.full(n, cap.true_m),
                    "capture": np.full(n, cap.capture, dtype=np.int64),
                    "frame": np.arange(1, n + 1, dtype=np.int64),
                    "range_m": cap.range_m,
                    "error_m": cap.error_m,
                }
            )
        )
    if not parts:
        dtypes = ("object", "bool", "int64", "float64", "int64", "int64", "float64", "float64")
        return pd.DataFrame({c: pd.Series(dtype=d) for c, d in zip(STATIC_COLUMNS, dtypes, strict=True)})
    return pd.concat(parts, ignore_index=True)[list(STATIC_COLUMNS)]


def convert_dataset(
    dataset: ZhangDataset, output: str | Path, *, table_format: str = "csv", tum: bool = True
) -> ConvertReport:
    """Write the tidy export of a dataset under ``output`` (see the module docstring for the tree).

    Parameters
    ----------
    dataset : ZhangDataset
    output : path-like
    table_format : {'csv', 'parquet'}
    tum : bool
        Also write the planned trajectories and the authors' fixes as TUM files.
    """
    if table_format not in ("csv", "parquet"):
        raise DatasetError(f"table format {table_format!r}; expected 'csv' or 'parquet'")
    out = check_folder_output(output)
    ext = f".{table_format}"
    for name, folder in [(f.name, True) for f in dataset.flights] + [(f"static_ranging{ext}", False)]:
        there = out / name  # before any work: a file where a flight folder goes (or the other way round)
        if there.exists() and there.is_dir() != folder:
            kind = "a folder" if there.is_dir() else "a file"
            raise ConfigError(
                f"{there}: exists and is {kind}; the output puts {'a folder' if folder else 'a file'} there"
            )
    range_rows = 0
    static = static_error_table(dataset.static)

    def write(tmp: Path) -> list[Path]:
        nonlocal range_rows
        files: list[Path] = []
        for flight in dataset.flights:
            folder = tmp / flight.name
            env = dataset.environment_of(flight)
            files.append(write_anchors(env.anchors, folder / f"anchors{ext}"))
            if flight.planned_m is not None:
                files.append(flight.truth_table().write(folder / f"truth{ext}"))
            if flight.measurements:
                ranges = flight.range_table()
                range_rows += len(ranges.frame)
                files.append(ranges.write(folder / f"ranges{ext}"))
                files.append(write_table(flight.fixes_table(), folder / f"authors_fixes{ext}"))
            if tum:
                files.extend(_tum_files(flight, folder / "tum"))
        if dataset.static:
            files.append(write_table(static, tmp / f"static_ranging{ext}"))
        return files

    # The tree goes to a temporary folder renamed at the end: a failed run leaves no half export.
    files = write_folder(out, write)
    return ConvertReport(out, files, range_rows, len(static))


def _tum_files(flight: Flight, folder: Path) -> list[Path]:
    files: list[Path] = []
    if flight.planned_m is not None:
        t = np.arange(1, flight.planned_m.shape[0] + 1, dtype=np.float64)
        files += write_tum_tags(folder, t, flight.planned_m, prefix="planned_uav")
    for c in flight.channels:
        pts = [p for p in flight.points if (p, c) in flight.measurements]
        if pts:
            files += write_tum_tags(
                folder, np.asarray(pts, np.float64), flight.fixes_m(c), prefix=f"fixes_ch{c}_uav"
            )
    return files
