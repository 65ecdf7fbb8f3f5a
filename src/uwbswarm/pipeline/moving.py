"""Anchors on a moving platform (seed 001's ground robot): windowed fixes in its frame, then in the world.

The anchors ride on one rigid body whose pose is known over time: a platform pose topic with the anchors'
body-frame offsets (a bag mapping's ``[platform]``), or each anchor's own world track, from which the body
frame is derived (:func:`platform_from_tracks`). At each output time the newest range of every link within
the window forms a snapshot, as for static anchors (:mod:`uwbswarm.pipeline.solve`); the platform pose is
interpolated to that time (position linearly, orientation by spherical linear interpolation), and
:func:`uwbswarm.coop.locate_from_ugv` solves the tag in the platform frame and maps it to the world.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation, Slerp

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import ConfigError, DatasetError
from uwbswarm.estimate import DEFAULT_SIGMA_M, Estimates
from uwbswarm.io.tables import InterRangeTable, RangeTable
from uwbswarm.pipeline.options import SolveOptions, TrackMode
from uwbswarm.pipeline.solve import SolveRun, check_time_unit, output_times, rate_and_age
from uwbswarm.solvers.mirror import Side

__all__ = ["platform_from_tracks", "solve_moving"]

Position = tuple[float, float, float]


def platform_from_tracks(tracks: pd.DataFrame) -> tuple[pd.DataFrame, dict[int, Position]]:
    """A body frame for anchors that move together, from their world tracks.

    Parameters
    ----------
    tracks : DataFrame
        ``t, anchor_id, x, y, z`` (s, m), at least 3 anchors.

    Returns
    -------
    platform : DataFrame
        ``t, x, y, z, qx, qy, qz, qw`` at the times of the first anchor's track: the rigid motion (Kabsch)
        that carries the anchors from their positions at the first time to each time.
    offsets : dict of int to (3,) tuple
        Each anchor's position at the first time relative to the anchors' centroid (the body frame).
    """
    ids = sorted(int(a) for a in tracks["anchor_id"].unique())
    if len(ids) < 3:
        raise DatasetError(f"moving anchors {ids}: a body frame needs at least 3 anchor tracks")
    first = tracks[tracks["anchor_id"] == ids[0]]
    t = first["t"].to_numpy(np.float64)
    pts = np.empty((len(t), len(ids), 3))
    for j, a in enumerate(ids):
        part = tracks[tracks["anchor_id"] == a].sort_values("t")
        for i, c in enumerate("xyz"):
            pts[:, j, i] = np.interp(t, part["t"].to_numpy(np.float64), part[c].to_numpy(np.float64))
    body = pts[0] - pts[0].mean(axis=0)
    pos = np.empty((len(t), 3))
    quat = np.empty((len(t), 4))
    for n in range(len(t)):
        centre = pts[n].mean(axis=0)
        rot, _ = Rotation.align_vectors(pts[n] - centre, body)  # R b_j ~ p_j - centre
        pos[n], quat[n] = centre, rot.as_quat()
    platform = pd.DataFrame({"t": t, "x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2]})
    platform = platform.assign(qx=quat[:, 0], qy=quat[:, 1], qz=quat[:, 2], qw=quat[:, 3])
    offsets = {a: (float(b[0]), float(b[1]), float(b[2])) for a, b in zip(ids, body, strict=True)}
    return platform, offsets


def _pose_at(platform: pd.DataFrame, t: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The platform's position (N, 3) and body-to-world rotation (N, 3, 3) at times inside its track."""
    pt = platform["t"].to_numpy(np.float64)
    order = np.argsort(pt, kind="stable")
    pt = pt[order]
    keep = np.r_[True, np.diff(pt) > 0]  # Slerp needs increasing times
    pt = pt[keep]
    xyz = platform[["x", "y", "z"]].to_numpy(np.float64)[order][keep]
    quat = platform[["qx", "qy", "qz", "qw"]].to_numpy(np.float64)[order][keep]
    pos = np.stack([np.interp(t, pt, xyz[:, i]) for i in range(3)], axis=1)
    if len(pt) == 1:
        rot = np.broadcast_to(Rotation.from_quat(quat[0]).as_matrix(), (len(t), 3, 3)).copy()
    else:
        rot = Slerp(pt, Rotation.from_quat(quat))(np.clip(t, pt[0], pt[-1])).as_matrix()
    return pos, rot


def solve_moving(
    ranges: RangeTable | None,
    inter: InterRangeTable | None,
    platform: pd.DataFrame,
    offsets: Mapping[int, Position],
    opts: SolveOptions,
    *,
    source: str = "ranges",
) -> SolveRun:
    """Windowed fixes of every tag against anchors on a moving platform (see the module notes).

    Parameters
    ----------
    ranges : RangeTable, optional
        Anchor-tag ranges keyed by ``t``.
    inter : InterRangeTable, optional
        Inter-node ranges; a row with one node among the platform's anchors is that anchor's range to the
        other node.
    platform : DataFrame
        ``t, x, y, z, qx, qy, qz, qw``: the platform's body-to-world pose over time.
    offsets : mapping of int to (3,) tuple
        Anchor id -> its position in the platform frame (m).
    opts : SolveOptions
        ``rate``/``at``, ``max_age``, ``sigma`` and ``side`` are used (``below`` takes tags below the anchors'
        plane; the default is above it).
    """
    if opts.track is not TrackMode.NONE:
        raise ConfigError("moving anchors are solved per window (--track none)")
    ids = np.array(sorted(offsets), dtype=np.int64)
    body = np.array([offsets[int(a)] for a in ids], dtype=np.float64)
    t_parts, tag_parts, anchor_parts, r_parts = [], [], [], []
    n_read = 0
    if ranges is not None:
        f = ranges.frame
        if "t" not in f.columns:
            raise DatasetError(f"{source}: moving anchors need range times in s (a 't' column)")
        n_read += len(f)
        t_parts.append(f["t"].to_numpy(np.float64))
        tag_parts.append(f["tag_id"].to_numpy(np.int64))
        anchor_parts.append(f["anchor_id"].to_numpy(np.int64))
        r_parts.append(f["range_m"].to_numpy(np.float64))
    if inter is not None:
        f = inter.frame
        a, b = f["node_a"].to_numpy(np.int64), f["node_b"].to_numpy(np.int64)
        a_in, b_in = np.isin(a, ids), np.isin(b, ids)
        one = a_in ^ b_in
        n_read += len(f)
        t_parts.append(f["t"].to_numpy(np.float64)[one])
        tag_parts.append(np.where(a_in, b, a)[one])
        anchor_parts.append(np.where(a_in, a, b)[one])
        r_parts.append(f["range_m"].to_numpy(np.float64)[one])
    if not t_parts:
        raise ConfigError("give the ranges of the tags to the moving anchors")
    t, tag, anchor, r = (np.concatenate(p) for p in (t_parts, tag_parts, anchor_parts, r_parts))
    known = np.isin(anchor, ids) & np.isfinite(r) & (r > 0)
    t, tag, anchor, r = t[known], tag[known], anchor[known], r[known]
    if not len(t):
        raise DatasetError(f"{source}: no range to the moving anchors {ids.tolist()}")
    tags = np.unique(tag)
    col = np.searchsorted(ids, anchor)
    k_of = np.searchsorted(tags, tag)
    notes: list[str] = [
        f"anchors {ids.tolist()} ride on a moving platform: fixes in its frame, then the world"
    ]
    links = k_of * len(ids) + col
    check_time_unit(t, links, opts, source)
    period, max_age = rate_and_age(t, links, opts, notes)
    out_t = output_times(t, period, opts)
    p_t = platform["t"].to_numpy(np.float64)
    inside = (out_t >= p_t.min()) & (out_t <= p_t.max())
    if not inside.all():
        notes.append(f"{int((~inside).sum())} output times outside the platform's pose track are left out")
    out_t = out_t[inside]
    from uwbswarm.coop import locate_from_ugv
    from uwbswarm.solvers.window import latest_in_window

    snap = latest_in_window(t, links, r, out_t, len(tags) * len(ids), max_age).reshape(
        len(out_t), len(tags), -1
    )
    pos, rot = _pose_at(platform, out_t)
    sigma = opts.sigma if opts.sigma is not None else DEFAULT_SIGMA_M
    n, k = len(out_t), len(tags)
    world, cov = np.full((n, k, 3), np.nan), np.full((n, k, 3, 3), np.nan)
    status = np.zeros((n, k), np.int64)
    for j in range(k):
        fix = locate_from_ugv(body, snap[:, j], pos, rot, sigma=sigma, above=opts.side is not Side.BELOW)
        world[:, j], cov[:, j], status[:, j] = fix.positions_world, fix.covariance_world, fix.status
    used = np.isfinite(snap).sum(axis=2).astype(np.int64)
    est = Estimates("t", out_t, tags, world, cov, used, status, None, None, "moving-anchors-window")
    counts = {"ranges": n_read, "ranges to the moving anchors": len(t)}
    return SolveRun([est], [None], "moving-anchors-window", "t", True, notes, counts)
