"""TUM RGB-D trajectory files (``timestamp tx ty tz qx qy qz qw``), the format evo's ``evo_ape tum`` reads.

One pose per line, space separated: time in seconds, position in metres, orientation as a unit quaternion in
x, y, z, w order. Lines starting with ``#`` are comments. UWB fixes carry no orientation, so the writer puts
the identity quaternion (0, 0, 0, 1) unless one is given.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import DatasetError

__all__ = ["TumTrajectory", "read_tum", "write_tum", "write_tum_tags"]

#: Tolerance on the norm of a quaternion read or written.
QUATERNION_NORM_ATOL = 1e-6


@dataclass(frozen=True, slots=True)
class TumTrajectory:
    """A trajectory as a TUM file holds it.

    Attributes
    ----------
    timestamps : (N,) float64, s
    positions : (N, 3) float64, m
    quaternions : (N, 4) float64
        Orientation, x y z w.
    """

    timestamps: FloatArray
    positions: FloatArray
    quaternions: FloatArray


def write_tum(
    path: str | Path,
    timestamps: npt.ArrayLike,
    positions: npt.ArrayLike,
    quaternions: npt.ArrayLike | None = None,
    *,
    skip_nan: bool = False,
) -> Path:
    """Write a TUM trajectory file.

    Parameters
    ----------
    path : path-like
    timestamps : (N,) float, s
        Strictly increasing.
    positions : (N, 3) float, m
    quaternions : (N, 4) float, optional
        x y z w; identity when omitted.
    skip_nan : bool
        Leave out poses with a non-finite position (evo cannot read NaN); by default they raise.

    Returns
    -------
    Path
    """
    path = Path(path)
    t = np.asarray(timestamps, dtype=np.float64)
    p = np.asarray(positions, dtype=np.float64)
    n = len(t)
    q = (
        np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
        if quaternions is None
        else np.asarray(quaternions, dtype=np.float64)
    )
    if t.shape != (n,) or p.shape != (n, 3) or q.shape != (n, 4):
        raise DatasetError(
            f"{path}: timestamps {t.shape}, positions {p.shape}, quaternions {q.shape}; "
            "expected (N,), (N, 3), (N, 4)"
        )
    finite = np.isfinite(p).all(axis=1) & np.isfinite(t)
    if not finite.all():
        if not skip_nan:
            row = int(np.flatnonzero(~finite)[0])
            raise DatasetError(
                f"{path}: pose {row} is not finite ({t[row]}, {p[row].tolist()}); use skip_nan=True"
            )
        t, p, q = t[finite], p[finite], q[finite]
    if np.any(np.diff(t) <= 0):
        raise DatasetError(f"{path}: timestamps must be strictly increasing")
    norms = np.linalg.norm(q, axis=1)
    if np.any(np.abs(norms - 1.0) > QUATERNION_NORM_ATOL):
        raise DatasetError(
            f"{path}: quaternion norms {norms.min():.6g}..{norms.max():.6g}; expected unit quaternions"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, np.column_stack([t, p, q]), fmt="%.9f", header="timestamp tx ty tz qx qy qz qw")
    return path


def write_tum_tags(
    folder: str | Path,
    timestamps: npt.ArrayLike,
    positions: npt.ArrayLike,
    tag_ids: npt.ArrayLike | None = None,
    *,
    prefix: str = "uav",
) -> tuple[Path, ...]:
    """One TUM file per tag, ``<folder>/<prefix><id>.txt``, poses with NaN positions left out.

    Parameters
    ----------
    folder : path-like
    timestamps : (N,) float, s
    positions : (N, K, 3) float, m
        NaN where a tag has no fix at that time.
    tag_ids : (K,) int, optional
        Default 1..K.
    prefix : str

    Returns
    -------
    tuple of Path
        The files written (a tag without any finite pose gets none).
    """
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 3 or p.shape[2] != 3:
        raise DatasetError(f"{folder}: positions have shape {p.shape}; expected (N, K, 3)")
    ids = np.arange(1, p.shape[1] + 1) if tag_ids is None else np.asarray(tag_ids, dtype=np.int64)
    if ids.shape != (p.shape[1],):
        raise DatasetError(f"{folder}: {ids.shape[0]} tag ids for {p.shape[1]} tags")
    out = []
    for k, tag in enumerate(ids.tolist()):
        if np.isfinite(p[:, k]).all(axis=1).any():
            out.append(write_tum(Path(folder) / f"{prefix}{tag}.txt", timestamps, p[:, k], skip_nan=True))
    return tuple(out)


def read_tum(path: str | Path) -> TumTrajectory:
    """Read a TUM trajectory file; DatasetError naming the path on a malformed line."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such file")
    try:
        data = np.loadtxt(path, comments="#", ndmin=2, dtype=np.float64)
    except ValueError as err:
        raise DatasetError(f"{path}: not a TUM trajectory (timestamp tx ty tz qx qy qz qw): {err}") from err
    if data.size == 0:
        data = data.reshape(0, 8)
    if data.shape[1] != 8:
        raise DatasetError(f"{path}: {data.shape[1]} columns; expected 8 (timestamp tx ty tz qx qy qz qw)")
    return TumTrajectory(data[:, 0].copy(), data[:, 1:4].copy(), data[:, 4:8].copy())
