"""Estimates into a new ROS 1 or ROS 2 bag, for rviz, evo (``evo_traj bag``) and ROS pipelines.

Per tag (and run, channel: ``/uwbswarm/run2/ch3/tag5/...``) of the estimate table, with the row times as
receive times and header stamps:

* ``/uwbswarm/tag<id>/pose``: ``geometry_msgs/PoseWithCovarianceStamped``, one per estimate with a position;
  the covariance is row-major 6 x 6 over x y z and the rotations about x y z, the position block from the
  table; without an orientation (plain fixes) the pose is the identity and the rotation variances are 1e6
  rad² (unknown);
* ``/uwbswarm/tag<id>/status``: ``std_msgs/String``, the status of each of those estimates (``OK``,
  ``ILL_CONDITIONED``, ...), at the same time: a pose message cannot say that its fix is weak or inconsistent;
* ``/uwbswarm/tag<id>/path``: ``nav_msgs/Path``, one message at the end holding every pose.

:func:`uwbswarm.io.bag_estimates.read_estimates_bag` reads such a bag back into the estimate table.

A ROS 1 bag is one ``.bag`` file; a ROS 2 bag is a folder (SQLite or MCAP storage). Either is written under a
temporary name beside the target and renamed into place, so a failed write leaves no half bag.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from uwbswarm.errors import DatasetError
from uwbswarm.io.estimates import trajectory_groups

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["STRING_TYPE", "UNKNOWN_ROTATION_VAR", "seconds_to_ns", "write_estimates_bag"]

#: Variance (rad²) written for the rotations of poses without an orientation: unknown, as ROS tools read it.
UNKNOWN_ROTATION_VAR = 1e6
_FRAME_ID = "world"
STRING_TYPE = "std_msgs/msg/String"


def seconds_to_ns(t: npt.NDArray[np.float64]) -> npt.NDArray[np.int64]:
    """Float seconds as int64 ns, whole seconds and the rest apart: ``t * 1e9`` in float64 is 256 ns coarse at
    today's epoch. A time read back (whole seconds + ns * 1e-9) is the float written wherever floats are
    coarser than 1 ns (Unix-epoch times); smaller times keep their ns."""
    whole = np.floor(t)
    ns: npt.NDArray[np.int64] = whole.astype(np.int64) * 1_000_000_000 + np.round((t - whole) * 1e9).astype(
        np.int64
    )
    return ns


def _messages(store: Any, part: pd.DataFrame) -> tuple[list[tuple[int, Any, Any]], Any]:
    """(receive ns, PoseWithCovarianceStamped, String of its status or None) per row with a position, and
    the Path of them all."""
    types = store.types
    header_t, time_t = types["std_msgs/msg/Header"], types["builtin_interfaces/msg/Time"]
    pose_t, point_t, quat_t = (types[f"geometry_msgs/msg/{n}"] for n in ("Pose", "Point", "Quaternion"))
    pwc_t = types["geometry_msgs/msg/PoseWithCovariance"]
    pwcs_t = types["geometry_msgs/msg/PoseWithCovarianceStamped"]
    ps_t, path_t = types["geometry_msgs/msg/PoseStamped"], types["nav_msgs/msg/Path"]
    string_t = types["std_msgs/msg/String"]
    seq = {"seq": 0} if "seq" in header_t.__dataclass_fields__ else {}  # ROS 1 headers count messages
    pos = part[["x", "y", "z"]].to_numpy(np.float64)
    quat = (
        part[["qx", "qy", "qz", "qw"]].to_numpy(np.float64)
        if {"qx", "qy", "qz", "qw"} <= set(part.columns)
        else np.tile([0.0, 0.0, 0.0, 1.0], (len(part), 1))
    )
    cov3 = np.zeros((len(part), 3, 3))
    for i, a in enumerate("xyz"):
        cov3[:, i, i] = part[f"sigma_{a}"].to_numpy(np.float64) ** 2 if f"sigma_{a}" in part.columns else 0.0
    for (i, j), name in (((0, 1), "cov_xy"), ((0, 2), "cov_xz"), ((1, 2), "cov_yz")):
        if name in part.columns:
            cov3[:, i, j] = cov3[:, j, i] = part[name].to_numpy(np.float64)
    ns = seconds_to_ns(part["t"].to_numpy(np.float64))
    ok = np.isfinite(pos).all(axis=1) & np.isfinite(quat).all(axis=1)
    status = (
        part["status"].fillna("").astype(str).to_numpy()
        if "status" in part.columns
        else np.full(len(part), None)
    )
    out, stamped = [], []
    for t, p, q, c, s in zip(ns[ok], pos[ok], quat[ok], np.nan_to_num(cov3[ok]), status[ok], strict=True):
        header = header_t(
            stamp=time_t(sec=int(t // 1_000_000_000), nanosec=int(t % 1_000_000_000)),
            frame_id=_FRAME_ID,
            **seq,
        )
        pose = pose_t(
            position=point_t(x=float(p[0]), y=float(p[1]), z=float(p[2])),
            orientation=quat_t(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
        )
        cov6 = np.zeros((6, 6))
        cov6[:3, :3] = c
        cov6[3:, 3:] = np.eye(3) * UNKNOWN_ROTATION_VAR  # no orientation covariance in the table
        msg = pwcs_t(header=header, pose=pwc_t(pose=pose, covariance=cov6.ravel()))
        out.append((int(t), msg, None if s is None else string_t(data=s)))
        stamped.append(ps_t(header=header, pose=pose))
    last = int(ns[ok][-1]) if ok.any() else 0
    path_header = header_t(
        stamp=time_t(sec=last // 1_000_000_000, nanosec=last % 1_000_000_000), frame_id=_FRAME_ID, **seq
    )
    return out, path_t(header=path_header, poses=stamped)


def write_estimates_bag(
    frame: pd.DataFrame, path: str | Path, *, ros2: bool | None = None, mcap: bool = False
) -> Path:
    """Write the estimate table as a ROS 1 bag (``.bag``, the default for that suffix) or a ROS 2 bag folder.

    Parameters
    ----------
    frame : DataFrame
        The estimate table, keyed by ``t`` (seconds: bags need times).
    path : path-like
    ros2 : bool, optional
        Default: ROS 1 for a ``.bag`` path, ROS 2 otherwise.
    mcap : bool
        ROS 2 storage: MCAP instead of SQLite.
    """
    from rosbags.typesys import Stores, get_typestore

    target = Path(path)
    if "t" not in frame.columns:
        raise DatasetError(f"{target}: bags need times in seconds; these estimates are keyed by epoch")
    use_ros2 = target.suffix.lower() != ".bag" if ros2 is None else ros2
    if target.exists() and (use_ros2 != target.is_dir()):
        raise DatasetError(f"{target}: exists and is not a {'folder' if use_ros2 else 'file'}")
    # Written beside the target and moved into place when complete. A ROS 2 bag is written inside a hidden
    # folder under its own name: the writer names the storage file after the bag's folder, and
    # metadata.yaml lists that name, so a bag written as ".name.part" would keep it once moved.
    target.parent.mkdir(parents=True, exist_ok=True)  # as every other output: missing folders are made
    staging = target.with_name(f".{target.name}.part")
    shutil.rmtree(staging, ignore_errors=True) if staging.is_dir() else staging.unlink(missing_ok=True)
    if use_ros2:
        staging.mkdir()
    tmp = staging / target.name if use_ros2 else staging
    store = get_typestore(Stores.ROS2_FOXY if use_ros2 else Stores.ROS1_NOETIC)
    pose_type, path_type = "geometry_msgs/msg/PoseWithCovarianceStamped", "nav_msgs/msg/Path"
    try:
        if use_ros2:
            from rosbags.rosbag2 import StoragePlugin
            from rosbags.rosbag2 import Writer as Writer2

            plugin = StoragePlugin.MCAP if mcap else StoragePlugin.SQLITE3
            writer: Any = Writer2(tmp, version=8, storage_plugin=plugin)
            serialize: Any = store.serialize_cdr
        else:
            from rosbags.rosbag1 import Writer as Writer1

            writer = Writer1(tmp)
            serialize = store.serialize_ros1
        with writer:
            for name, part in trajectory_groups(frame, sep="/"):
                topic = f"/uwbswarm/{name}"
                part = part.sort_values("t", kind="stable")
                poses, path_msg = _messages(store, part)
                pose_conn = writer.add_connection(f"{topic}/pose", pose_type, typestore=store)
                path_conn = writer.add_connection(f"{topic}/path", path_type, typestore=store)
                has_status = "status" in part.columns
                if has_status:
                    status_conn = writer.add_connection(f"{topic}/status", STRING_TYPE, typestore=store)
                for t, msg, status in poses:
                    writer.write(pose_conn, t, serialize(msg, pose_type))
                    if has_status:
                        writer.write(status_conn, t, serialize(status, STRING_TYPE))
                if poses:  # a tag without a position has no path (one at time 0 would span the bag to 1970)
                    writer.write(path_conn, poses[-1][0], serialize(path_msg, path_type))
        if target.is_dir():
            shutil.rmtree(target)
        os.replace(tmp, target)
    finally:
        if staging.is_dir():
            shutil.rmtree(staging, ignore_errors=True)
        else:
            staging.unlink(missing_ok=True)
    return target
