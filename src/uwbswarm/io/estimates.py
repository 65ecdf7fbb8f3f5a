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
``.db3``     a ROS 2 bag of the same messages, SQLite storage: the folder ``name/`` for ``name.db3``
``.mcap``    the same with MCAP storage
===========  ===========================================================================================

Every file is written to a temporary name beside it and renamed into place, so that a run that fails or
is killed leaves either the whole file or none (:func:`uwbswarm.io.outputs.write_atomic`).
:func:`check_output` validates a path before any work is done.

:func:`read_ndjson` reads both NDJSON forms back as an estimate table: the rows ``solve -o x.ndjson``
writes, and the records of ``live -o x.ndjson`` (its ``fix`` records, at the device's time ``t_device``,
the clock of the ranges and of a bag's truth).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from uwbswarm.errors import ConfigError, DatasetError
from uwbswarm.estimate import position_columns
from uwbswarm.io.outputs import check_parent, write_atomic

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "ESTIMATE_SUFFIXES",
    "ROS2_SUFFIXES",
    "check_output",
    "ndjson_objects",
    "read_estimates",
    "read_ndjson",
    "trajectory_groups",
    "write_estimates",
    "write_tum_folder",
]

ESTIMATE_SUFFIXES = (".csv", ".parquet", ".ndjson", ".tum", ".bag", ".db3", ".mcap")
#: Suffixes that name a ROS 2 bag folder (the path without the suffix) and its storage.
ROS2_SUFFIXES = (".db3", ".mcap")

log = logging.getLogger(__name__)


def check_output(
    path: str | Path,
    suffixes: tuple[str, ...] = ESTIMATE_SUFFIXES,
    inputs: Iterable[str | Path | None] = (),
) -> Path:
    """Check that ``path`` can be written (known suffix, not a folder, parent a writable folder), that it is
    none of the command's ``inputs``, and that a bag there (``.bag``, or the ROS 2 folder of ``.db3`` /
    ``.mcap``) is one uwbswarm wrote: a recording, or any other folder, is never replaced."""
    p = Path(path)
    ros2 = p.suffix.lower() in ROS2_SUFFIXES
    if p.is_dir() and not ros2:
        # Before the suffix: a folder's name has none, and "unknown output format ''" hid what it was.
        bag = [s for s in suffixes if s in ROS2_SUFFIXES]
        hint = f" (a ROS 2 bag as that folder is named by its storage: {p}{' or '.join(bag)})" if bag else ""
        raise ConfigError(f"{p}: is a folder; expected a file name ending in {', '.join(suffixes)}{hint}")
    if p.suffix.lower() not in suffixes:
        raise ConfigError(f"{p}: unknown output format {p.suffix!r}; expected one of {', '.join(suffixes)}")
    target = p.with_suffix("") if ros2 else p
    if ros2 and target.exists() and not target.is_dir():
        raise ConfigError(f"{p}: the ROS 2 bag folder {target} exists and is not a folder")
    for given in inputs:
        if given is not None and target.exists() and Path(given).exists():
            source = Path(given).parent if Path(given).name == "metadata.yaml" else Path(given)
            inside = target.is_dir() and target.resolve() in source.resolve().parents
            if source.resolve() == target.resolve() or inside:
                where = "is" if not inside else "holds"
                raise ConfigError(
                    f"{p}: the output {where} the input {given}; it would be lost: choose another output"
                )
    if target.exists() and (p.suffix.lower() in ROS2_SUFFIXES or p.suffix.lower() == ".bag"):
        _check_own_bag(p, target)
    check_parent(p)
    return p


def _check_own_bag(p: Path, target: Path) -> None:
    """An existing output bag is replaced only when it holds uwbswarm's estimate topics alone."""
    from uwbswarm.io.bagfile import is_bag

    if target.is_dir():
        # The writer replaces the whole folder: it may hold the bag's own files alone.
        own = {"metadata.yaml"} if is_bag(target) else set()
        entries = sorted(
            e.name for e in target.iterdir() if e.name not in own and not (own and e.suffix in ROS2_SUFFIXES)
        )
        if entries:
            what = "a bag with other files beside it" if own else "not a bag"
            raise ConfigError(
                f"{p}: the ROS 2 bag would replace the folder {target}, which is {what} and holds "
                f"{', '.join(entries[:5])}{' ...' if len(entries) > 5 else ''}; choose another output"
            )
        if not own:
            return
    from uwbswarm.io.bag_messages import bag_index
    from uwbswarm.io.bagfile import open_bag

    index = bag_index(target)
    if index is not None:
        topics = set(index.topics)
    else:
        with open_bag(target) as reader:
            topics = {c.topic for c in reader.connections}
    foreign = sorted(t for t in topics if not t.startswith("/uwbswarm/"))
    if foreign:
        listed = ", ".join(foreign[:4]) + (" ..." if len(foreign) > 4 else "")
        raise ConfigError(
            f"{p}: {target} holds a recording ({listed}), not uwbswarm's estimates; it is never replaced: "
            "choose another output"
        )
    if target.is_dir():
        stored = sorted({e.suffix.lower() for e in target.iterdir() if e.suffix.lower() in ROS2_SUFFIXES})
        if stored and p.suffix.lower() not in stored:
            # X.db3 and X.mcap are both the folder X: one must not replace the other unasked.
            raise ConfigError(
                f"{p}: the folder {target} holds a bag written as -o {target}{stored[0]}, which this output "
                f"would replace: choose another output, or remove {target} first"
            )


def _atomic(path: Path, write: Callable[[Path], object]) -> Path:
    """Every writer of this module goes through this one name (tests replace it to fail a write)."""
    return write_atomic(path, write)


def _write_text(path: Path, text: str) -> Path:
    return _atomic(path, lambda tmp: tmp.write_text(text))


def trajectory_groups(frame: pd.DataFrame, sep: str = "_") -> list[tuple[str, pd.DataFrame]]:
    """The estimate table split into one trajectory per (run, channel, tag), each with its name
    (``tag5``, ``run2_ch3_tag5``...; the parts joined by ``sep``: a bag's topics take ``/``, so that a run
    named ``a_ch3`` reads back as itself), for the writers that keep one trajectory per file or topic."""
    cols = [c for c in ("run", "channel", "tag_id") if c in frame.columns]
    out = []
    for values, part in frame.groupby(cols, sort=True):
        vals = values if isinstance(values, tuple) else (values,)
        names = dict(run="run", channel="ch", tag_id="tag")
        # A whole number read as a float (a column with a gap) is named as the number it is: ch2, not ch2.0.
        vals = tuple(int(v) if isinstance(v, float) and v.is_integer() else v for v in vals)
        out.append((sep.join(f"{names[c]}{v}" for c, v in zip(cols, vals, strict=True)), part))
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
    p = check_output(path)
    suffix = p.suffix.lower()
    if suffix == ".csv":
        return [_atomic(p, lambda tmp: frame.to_csv(tmp, index=False))]
    if suffix == ".parquet":
        return [_atomic(p, lambda tmp: frame.to_parquet(tmp, index=False))]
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
    if suffix in ROS2_SUFFIXES:
        from uwbswarm.io.bag_writer import write_estimates_bag

        return [write_estimates_bag(frame, p.with_suffix(""), ros2=True, mcap=suffix == ".mcap")]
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


def read_estimates(path: str | Path) -> pd.DataFrame:
    """An estimate table from any file uwbswarm writes it to: a table (.csv, .parquet, .ndjson) or a bag
    (:func:`uwbswarm.io.bag_estimates.read_estimates_bag`); TUM files hold no tag or covariance and are not
    read back. ``out.db3`` or ``out.mcap`` names the ROS 2 bag folder ``out`` that ``-o`` wrote for it."""
    from uwbswarm.io.bagfile import is_bag

    p = Path(path)
    if p.suffix.lower() in ROS2_SUFFIXES and not p.exists() and is_bag(p.with_suffix("")):
        path = p.with_suffix("")
    if is_bag(path):
        from uwbswarm.io.bag_estimates import read_estimates_bag

        return read_estimates_bag(path)
    if p.suffix.lower() == ".tum":
        raise DatasetError(
            f"{path}: a TUM trajectory holds no tag, status or covariance, so it is not read back as "
            "estimates; give the .csv, .parquet, .ndjson or bag that solve writes beside it (evo reads TUM: "
            "evo_ape tum truth.tum est.tum)"
        )
    from uwbswarm.io.tables import read_table

    return read_table(path)


def ndjson_objects(path: str | Path) -> list[tuple[int, dict[str, Any]]]:
    """(line number, object) of every JSON object line of an NDJSON file. A last line cut short (a run
    killed mid-write: no newline after it, and whole records before it) is left out with a warning; any
    other line that is not a JSON object is an error naming the file and line. ``NaN`` and ``Infinity``, as
    Python's json module writes them, are read."""
    import json

    import orjson

    p = Path(path)
    try:
        lines = p.read_bytes().split(b"\n")
    except OSError as err:
        raise DatasetError(f"{p}: cannot read: {err.strerror or err}") from err
    out: list[tuple[int, dict[str, Any]]] = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            rec = orjson.loads(line)
        except orjson.JSONDecodeError as err:
            try:
                rec = json.loads(line)  # NaN, Infinity: not JSON, but what json.dumps writes by default
            except ValueError:
                if number == len(lines) and out:  # no newline after it: the writer stopped in it
                    log.warning(
                        "%s: line %d is cut short (a run stopped while writing it): left out", p, number
                    )
                    break
                raise DatasetError(f"{p}: line {number} is not JSON: {err}") from err
        if not isinstance(rec, dict):
            raise DatasetError(f"{p}: line {number} is not a JSON object")
        out.append((number, rec))
    return out


def read_ndjson(path: str | Path) -> pd.DataFrame:
    """The estimate table of an NDJSON file: ``solve``'s rows, or the ``fix`` records of ``live`` (see the
    module docstring); its lines as :func:`ndjson_objects` reads them."""
    import pandas as pd

    p = Path(path)
    records = [rec for _, rec in ndjson_objects(p)]
    if any("type" in r for r in records):
        return _live_fixes(p, [r for r in records if r.get("type") == "fix"])
    return pd.DataFrame.from_records(records)


def _live_fixes(path: Path, fixes: list[dict[str, object]]) -> pd.DataFrame:
    """``live``'s fix records as estimate rows: ``t`` the device time, the covariance's six numbers (xx, xy,
    xz, yy, yz, zz) as sigma_x/y/z and cov_xy/xz/yz."""
    import pandas as pd

    if not fixes:
        raise DatasetError(f"{path}: holds no fix records")
    frame = pd.DataFrame.from_records(fixes)
    time = frame["t_device"] if "t_device" in frame.columns else frame["t"]
    upper = np.array([[np.nan if v is None else v for v in c] for c in frame["cov"]], dtype=np.float64)
    if upper.ndim != 2 or upper.shape[1] != 6:
        raise DatasetError(f"{path}: fix records' cov holds {upper.shape[-1]} numbers; expected 6")
    cov = upper[:, [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(-1, 3, 3)  # xx xy xz yy yz zz, symmetric
    out = pd.DataFrame(
        {
            "t": time.astype(float),
            "tag_id": frame["tag"].astype(np.int64),
            **position_columns(frame[["x", "y", "z"]].to_numpy(dtype=np.float64), cov),
            **{c: frame[c].astype(float) for c in ("vx", "vy", "vz") if c in frame.columns},
            "n_ranges": frame["n_used"].astype(np.int64) if "n_used" in frame.columns else 0,
            "status": frame["status"],
        }
    )
    return out
