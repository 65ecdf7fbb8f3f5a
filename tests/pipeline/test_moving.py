"""Anchors on a moving ground platform, from a bag: its Odometry, or each anchor's own pose topic."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from bag_synthetic import write_bag
from uwbswarm.cli.main import main
from uwbswarm.pipeline import platform_from_tracks

T0 = 1_700_000_000 * 1_000_000_000
OFFSETS = {1: (0.6, 0.6, 0.3), 2: (-0.6, 0.6, 0.3), 3: (-0.6, -0.6, 0.3), 4: (0.6, -0.6, 0.4)}
STEPS = 60  # 3 s at 20 Hz


def _platform(t: float) -> tuple[np.ndarray, Rotation]:
    return np.array([0.5 * t, 0.2 * t, 0.0]), Rotation.from_euler("z", 0.2 * t)


def _tag(t: float) -> np.ndarray:
    return np.array([1.0 + 0.3 * t, 2.0, 3.0 + 0.1 * t])


def _scene(store: Any, own_topics: bool) -> list[tuple[str, str, int, Any]]:
    ty = store.types
    header_t, time_t = ty["std_msgs/msg/Header"], ty["builtin_interfaces/msg/Time"]
    pose_t, point_t, quat_t = (ty[f"geometry_msgs/msg/{n}"] for n in ("Pose", "Point", "Quaternion"))
    pwc, twc, twist, vec = (
        ty[f"geometry_msgs/msg/{n}"]
        for n in ("PoseWithCovariance", "TwistWithCovariance", "Twist", "Vector3")
    )
    odom_t, ps_t, rng_t = (
        ty["nav_msgs/msg/Odometry"],
        ty["geometry_msgs/msg/PoseStamped"],
        ty["sensor_msgs/msg/Range"],
    )
    extra = {"seq": 0} if "seq" in header_t.__dataclass_fields__ else {}

    def hdr(ns: int) -> Any:
        return header_t(stamp=time_t(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="odom", **extra)

    def pose(p: np.ndarray, q: np.ndarray) -> Any:
        return pose_t(
            position=point_t(x=float(p[0]), y=float(p[1]), z=float(p[2])),
            orientation=quat_t(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
        )

    out = []
    cov = np.zeros(36)
    zero = vec(x=0.0, y=0.0, z=0.0)
    for k in range(STEPS):
        t_ns = T0 + k * 50_000_000
        s = k * 0.05
        p, rot = _platform(s)
        if own_topics:
            for a, b in OFFSETS.items():
                w = p + rot.apply(b)
                out.append(
                    (
                        f"/anchor_{a}",
                        "geometry_msgs/msg/PoseStamped",
                        t_ns,
                        ps_t(header=hdr(t_ns), pose=pose(w, [0, 0, 0, 1])),
                    )
                )
        else:
            msg = odom_t(
                header=hdr(t_ns),
                child_frame_id="base_link",
                pose=pwc(pose=pose(p, rot.as_quat()), covariance=cov),
                twist=twc(twist=twist(linear=zero, angular=zero), covariance=cov),
            )
            out.append(("/odom", "nav_msgs/msg/Odometry", t_ns, msg))
        for a, b in OFFSETS.items():
            tr = t_ns + a * 2_000_000
            sr = (tr - T0) * 1e-9
            pa, ra = _platform(sr)
            d = float(np.linalg.norm(_tag(sr) - (pa + ra.apply(b))))
            h = hdr(tr)
            msg = rng_t(header=h, radiation_type=0, field_of_view=0.0, min_range=0.0, max_range=0.0, range=d)
            out.append((f"/uwb/tof/n_{a}/n_9/distance", "sensor_msgs/msg/Range", tr, msg))
    return sorted(out, key=lambda m: m[2])


@pytest.mark.parametrize("own_topics", [False, True])
def test_moving_platform_from_a_bag(tmp_path: Path, own_topics: bool) -> None:
    bag = write_bag(tmp_path / "run.bag", lambda s: _scene(s, own_topics), "ros1")
    m = tmp_path / "map.toml"
    if own_topics:
        m.write_text("[anchors]\n" + "".join(f'{a} = "/anchor_{a}"\n' for a in OFFSETS))
    else:
        rows = ", ".join(f"{a} = [{b[0]}, {b[1]}, {b[2]}]" for a, b in OFFSETS.items())
        m.write_text(f'[platform]\npose = "/odom"\nanchors = {{ {rows} }}\n')
    out = tmp_path / "fixes.csv"
    assert main(["solve", "--ranges", str(bag), "--map", str(m), "--max-age", "0.06", "-o", str(out)]) == 0
    fixes = pd.read_csv(out)
    ok = fixes[fixes["status"] == "OK"]
    assert len(ok) > 0.8 * len(fixes) > 40
    truth = np.array([_tag(t - T0 * 1e-9) for t in ok["t"]])
    err = np.linalg.norm(ok[["x", "y", "z"]].to_numpy() - truth, axis=1)
    # Ranges of one window span up to 60 ms of platform motion (0.54 m/s, 0.2 rad/s): centimetres.
    assert np.median(err) < 0.05 and err.max() < 0.2, (np.median(err), err.max())
    convert = tmp_path / "conv"
    assert main(["bag", "convert", str(bag), "--map", str(m), "-o", str(convert)]) == 0
    tracks = pd.read_csv(convert / "anchor_tracks.csv")
    assert sorted(tracks["anchor_id"].unique()) == [1, 2, 3, 4]


def test_platform_from_tracks_recovers_the_rigid_motion() -> None:
    rows = []
    for k in range(5):
        p, rot = _platform(0.5 * k)
        for a, b in OFFSETS.items():
            w = p + rot.apply(b)
            rows.append((0.5 * k, a, *w))
    tracks = pd.DataFrame(rows, columns=["t", "anchor_id", "x", "y", "z"])
    platform, offsets = platform_from_tracks(tracks)
    for k in range(5):
        q = platform.iloc[k]
        rot = Rotation.from_quat(q[["qx", "qy", "qz", "qw"]].to_numpy(float))
        for a, b in offsets.items():
            w = q[["x", "y", "z"]].to_numpy(float) + rot.apply(b)
            want = tracks[(tracks["t"] == 0.5 * k) & (tracks["anchor_id"] == a)][["x", "y", "z"]].to_numpy()[
                0
            ]
            assert np.allclose(w, want, atol=1e-9)


def test_moving_anchors_refuse_times_in_milliseconds() -> None:
    """As solve's fixed anchors do: a 20 Hz link's ranges 50 "s" apart are t in ms, one error naming it."""
    from uwbswarm.errors import DatasetError
    from uwbswarm.io.tables import RangeTable
    from uwbswarm.pipeline import SolveOptions
    from uwbswarm.pipeline.moving import solve_moving

    t = np.repeat(np.arange(40) * 50.0, 4)
    frame = pd.DataFrame({"t": t, "tag_id": 9, "anchor_id": np.tile([1, 2, 3, 4], 40), "range_m": 3.0})
    platform = pd.DataFrame(
        {"t": [0.0, 2000.0], "x": 0.0, "y": 0.0, "z": 0.0, "qx": 0.0, "qy": 0.0, "qz": 0.0}
    )
    platform["qw"] = 1.0
    with pytest.raises(DatasetError, match=r"^r.csv: column 't': a link's ranges lie a median 50 s apart"):
        solve_moving(RangeTable.from_frame(frame), None, platform, OFFSETS, SolveOptions(), source="r.csv")
