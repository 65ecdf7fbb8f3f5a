"""Writers of the estimate table (:mod:`uwbswarm.estimate`): CSV, Parquet, NDJSON and TUM.

===========  ===========================================================================================
suffix       what is written
===========  ===========================================================================================
``.csv``     the estimate table
``.parquet`` the same, typed (pyarrow)
``.ndjson``  one JSON object per row (NaN as null), for streaming tools
``.tum``     TUM trajectories (``t x y z qx qy qz qw``; the identity orientation unless the estimates are
             poses) per tag, with real seconds: ``name.tum`` for one tag, ``name_tag<id>.tum`` per tag
             otherwise (and ``_run<r>``, ``_ch<c>`` when the table has those columns), as evo reads them
``.bag``     a ROS 1 bag: ``PoseWithCovarianceStamped`` and ``Path`` per tag (:mod:`uwbswarm.io.bag_writer`)
===========  ===========================================================================================

Every file is written to a temporary name beside it and renamed into place, so that a run that fails or
is killed leaves either the whole file or none (:func:`write_atomic`; :func:`uwbswarm.io.tables.write_table`
writes every table that way too). A whole tree (a converted dataset, a simulated campaign) is written into a
temporary folder beside its destination and renamed into place at the end (:func:`write_folder`).
:func:`check_output` and :func:`check_folder_output` validate a path before any work is done.
"""

from __future__ import annotations

import os
import secrets
import shutil
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from uwbswarm.errors import ConfigError, DatasetError

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "ESTIMATE_SUFFIXES",
    "check_folder_output",
    "check_output",
    "trajectory_groups",
    "write_atomic",
    "write_estimates",
    "write_folder",
    "write_tum_folder",
]

ESTIMATE_SUFFIXES = (".csv", ".parquet", ".ndjson", ".tum", ".bag")


def check_output(path: str | Path, suffixes: tuple[str, ...] = ESTIMATE_SUFFIXES) -> Path:
    """Check that ``path`` can be written (known suffix, not a folder, parent a writable folder)."""
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise ConfigError(f"{p}: unknown output format {p.suffix!r}; expected one of {', '.join(suffixes)}")
    if p.is_dir():
        raise ConfigError(f"{p}: is a folder; expected a file name")
    _writable_ancestor(p)
    return p


def _writable_ancestor(p: Path) -> None:
    """The nearest existing ancestor of ``p`` must be a writable folder (the missing ones are created)."""
    probe = p.parent if str(p.parent) else Path(".")
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        raise ConfigError(f"{p}: parent {probe} is not a folder")
    if not os.access(probe, os.W_OK):
        raise ConfigError(f"{p}: folder {probe} is not writable")


def check_folder_output(path: str | Path) -> Path:
    """Check that the folder ``path`` can be written (not a file, its parent a writable folder)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{p}: exists and is not a folder")
    _writable_ancestor(p)
    return p


def _atomic(path: Path, write: Callable[[Path], object]) -> Path:
    tmp = path.with_name(f".{path.stem}.part{path.suffix}")  # the suffix still names the format
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write(tmp)
        os.replace(tmp, path)
    except OSError as err:
        raise ConfigError(f"{path}: cannot write: {err.strerror or err}") from err
    finally:
        tmp.unlink(missing_ok=True)
    return path


def write_atomic(path: str | Path, write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it to ``path``.

    A failure (or a kill) leaves the previous file, or none; an ``OSError`` becomes a one-line
    :class:`~uwbswarm.errors.ConfigError` naming the path.
    """
    return _atomic(Path(path), write)


def write_folder(folder: str | Path, write: Callable[[Path], Iterable[Path]]) -> tuple[Path, ...]:
    """Write a tree with ``write(tmp)`` into a temporary folder beside ``folder``, then move it into place.

    When ``folder`` does not exist the temporary folder is renamed to it. When it does, each top-level entry
    of the new tree replaces the entry of the same name (a folder is swapped whole); the other entries stay.
    A failed ``write``, or an entry where a file should replace a folder or the other way round (checked
    before anything is moved), leaves ``folder`` as it was and no temporary folder behind.

    Returns
    -------
    tuple of Path
        The paths ``write`` returned, moved to their places under ``folder``.
    """
    target = check_folder_output(folder)
    tmp = target.with_name(f".{target.name}.part-{os.getpid()}-{secrets.token_hex(4)}")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp.mkdir()  # mkdir, not mkdtemp: the folder gets the umask's mode, as any folder the user makes
        written = tuple(write(tmp))
        _move_entries(tmp, target)
    except OSError as err:
        raise ConfigError(f"{target}: cannot write: {err.strerror or err}") from err
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return tuple(target / p.relative_to(tmp) for p in written)


def _move_entries(tmp: Path, target: Path) -> None:
    if not target.exists():
        os.replace(tmp, target)
        return
    entries = sorted(tmp.iterdir())
    for new in entries:
        old = target / new.name
        if (old.exists() or old.is_symlink()) and old.is_dir() != new.is_dir():
            have, need = ("a folder", "a file") if old.is_dir() else ("a file", "a folder")
            raise ConfigError(f"{old}: exists and is {have}; the output puts {need} there")
    for new in entries:
        old = target / new.name
        if new.is_dir() and old.is_dir():
            aside = tmp / f".previous-{new.name}"  # removed with tmp
            os.replace(old, aside)
            os.replace(new, old)
        else:
            os.replace(new, old)


def _write_text(path: Path, text: str) -> Path:
    return _atomic(path, lambda tmp: tmp.write_text(text))


def trajectory_groups(frame: pd.DataFrame) -> list[tuple[str, pd.DataFrame]]:
    """The estimate table split into one trajectory per (run, channel, tag), each with its name
    (``tag5``, ``run2_ch3_tag5``...), for the writers that keep one trajectory per file or topic."""
    cols = [c for c in ("run", "channel", "tag_id") if c in frame.columns]
    out = []
    for values, part in frame.groupby(cols, sort=True):
        vals = values if isinstance(values, tuple) else (values,)
        names = dict(run="run", channel="ch", tag_id="tag")
        out.append(("_".join(f"{names[c]}{v}" for c, v in zip(cols, vals, strict=True)), part))
    return out


def _tum_lines(part: pd.DataFrame) -> str:
    pos = part[["x", "y", "z"]].to_numpy(np.float64)
    t = part["t"].to_numpy(np.float64)
    ok = np.isfinite(pos).all(axis=1)
    if {"qx", "qy", "qz", "qw"} <= set(part.columns):  # a rigid-body pose's own orientation
        quat = part[["qx", "qy", "qz", "qw"]].to_numpy(np.float64)
        ok &= np.isfinite(quat).all(axis=1)
        rows = [
            f"{ti:.9f} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}"
            for ti, p, q in zip(t[ok], pos[ok], quat[ok], strict=True)
        ]
    else:  # positions only: the identity orientation
        rows = [
            f"{ti:.9f} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f} 0 0 0 1" for ti, p in zip(t[ok], pos[ok], strict=True)
        ]
    return "# timestamp tx ty tz qx qy qz qw (uwbswarm estimates)\n" + "".join(r + "\n" for r in rows)


def write_estimates(frame: pd.DataFrame, path: str | Path) -> list[Path]:
    """Write the estimate table by suffix (see the module docstring); returns the files written."""
    from uwbswarm.io.tables import write_table

    p = check_output(path)
    suffix = p.suffix.lower()
    if suffix in (".csv", ".parquet"):
        return [_atomic(p, lambda tmp: write_table(frame, tmp))]
    if suffix == ".ndjson":
        import orjson

        def ndjson(tmp: Path) -> None:
            records = frame.replace({np.nan: None}).to_dict(orient="records")
            with open(tmp, "wb") as fh:
                for rec in records:
                    fh.write(orjson.dumps(rec, option=orjson.OPT_SERIALIZE_NUMPY) + b"\n")

        return [_atomic(p, ndjson)]
    if suffix == ".bag":
        from uwbswarm.io.bag_writer import write_estimates_bag

        return [write_estimates_bag(frame, p)]
    if "t" not in frame.columns:
        raise DatasetError(f"{p}: TUM files need times in seconds; these estimates are keyed by epoch")
    groups = trajectory_groups(frame)
    if len(groups) == 1:
        text = _tum_lines(groups[0][1])
        return [_atomic(p, lambda tmp: tmp.write_text(text))]
    out = []
    for label, part in groups:
        target = p.with_name(f"{p.stem}_{label}{p.suffix}")
        out.append(_write_text(target, _tum_lines(part)))
    return out


def write_tum_folder(frame: pd.DataFrame, folder: str | Path) -> list[Path]:
    """One TUM file per tag (and run, channel) in ``folder``: ``tag<id>.tum``."""
    d = Path(folder)
    if d.exists() and not d.is_dir():
        raise ConfigError(f"{d}: exists and is not a folder")
    if "t" not in frame.columns:
        raise DatasetError(f"{d}: TUM files need times in seconds; these estimates are keyed by epoch")
    out = []
    for label, part in trajectory_groups(frame):
        target = d / f"{label}.tum"
        out.append(_write_text(target, _tum_lines(part)))
    return out
