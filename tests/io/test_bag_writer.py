"""Estimates written into ROS 1 and ROS 2 bags and read back with rosbags."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uwbswarm.errors import DatasetError
from uwbswarm.io.bag_estimates import read_estimates_bag
from uwbswarm.io.bag_writer import UNKNOWN_ROTATION_VAR, write_estimates_bag
from uwbswarm.io.estimates import read_estimates, write_estimates

SAME = 1e-9


def _table() -> pd.DataFrame:
    t = 1.7e9 + np.arange(5) * 0.1
    rows = []
    for tag in (5, 6):
        rows.append(
            pd.DataFrame(
                {
                    "t": t,
                    "tag_id": tag,
                    "x": np.arange(5.0) + tag,
                    "y": 2.0,
                    "z": 1.0,
                    "sigma_x": 0.1,
                    "sigma_y": 0.2,
                    "sigma_z": 0.3,
                    "cov_xy": 0.001,
                    "cov_xz": 0.0,
                    "cov_yz": 0.002,
                    "n_ranges": 4,
                    "status": "OK",
                }
            )
        )
    frame = pd.concat(rows, ignore_index=True)
    frame.loc[2, "x"] = np.nan  # no estimate: left out
    return frame


def _read(path: Path) -> dict[str, list[tuple[int, object]]]:
    from rosbags.highlevel import AnyReader

    out: dict[str, list[tuple[int, object]]] = {}
    with AnyReader([path]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return out


@pytest.mark.parametrize("ros2", [False, True])
def test_estimates_round_trip_through_a_bag(tmp_path: Path, ros2: bool) -> None:
    target = tmp_path / ("fixes" if ros2 else "fixes.bag")
    write_estimates_bag(_table(), target, ros2=ros2)
    msgs = _read(target)
    assert sorted(msgs) == [
        "/uwbswarm/tag5/path",
        "/uwbswarm/tag5/pose",
        "/uwbswarm/tag5/status",
        "/uwbswarm/tag6/path",
        "/uwbswarm/tag6/pose",
        "/uwbswarm/tag6/status",
    ]
    poses = msgs["/uwbswarm/tag5/pose"]
    assert len(poses) == 4  # the NaN row is left out
    t0, first = poses[0]
    assert t0 == round(1.7e9 * 1e9)
    pose = first.pose.pose  # type: ignore[attr-defined]
    assert (pose.position.x, pose.position.y, pose.position.z) == (5.0, 2.0, 1.0)
    cov = np.asarray(first.pose.covariance).reshape(6, 6)  # type: ignore[attr-defined]
    np.testing.assert_allclose(np.diag(cov)[:3], [0.01, 0.04, 0.09], atol=SAME)
    assert cov[0, 1] == pytest.approx(0.001) and cov[3, 3] == UNKNOWN_ROTATION_VAR
    path = msgs["/uwbswarm/tag6/path"]
    assert len(path) == 1 and len(path[0][1].poses) == 5  # type: ignore[attr-defined]
    status = msgs["/uwbswarm/tag5/status"]
    assert [t for t, _ in status] == [t for t, _ in poses] and status[0][1].data == "OK"  # type: ignore[attr-defined]


@pytest.mark.parametrize("suffix", [".bag", ".db3", ".mcap"])
def test_estimates_read_back_from_a_bag_are_the_table_written(tmp_path: Path, suffix: str) -> None:
    """Every column a pose message holds comes back as written, bit for bit, with the run, channel and
    status; the rows without a position are the ones left out."""
    frame = _table()
    frame["status"] = np.where(frame.index % 3 == 0, "ILL_CONDITIONED", "OK")
    frame.insert(0, "run", "a_ch3")  # a run name that reads as a channel when joined by "_"
    frame.insert(3, "channel", 2)
    frame.loc[frame["tag_id"] == 6, "t"] += 1e-7  # sub-microsecond times survive (ns in the bag)
    out = write_estimates(frame, tmp_path / f"fixes{suffix}")[0]
    back = read_estimates(tmp_path / f"fixes{suffix}")  # out.db3 names the folder out that -o wrote
    assert out == (tmp_path / "fixes.bag" if suffix == ".bag" else tmp_path / "fixes")
    kept = frame[frame["x"].notna()].sort_values(["t", "run", "channel", "tag_id"], ignore_index=True)
    assert list(back.columns) == [c for c in kept.columns if c not in ("n_ranges",)]
    pd.testing.assert_frame_equal(back, kept[back.columns], check_exact=True)


def test_a_tag_without_a_position_writes_no_path_at_time_0(tmp_path: Path) -> None:
    from uwbswarm.io.bags import bag_info

    frame = _table()
    frame.loc[frame["tag_id"] == 6, ["x", "y", "z"]] = np.nan
    write_estimates_bag(frame, tmp_path / "f.bag")
    info = bag_info(tmp_path / "f.bag")
    assert info.duration_s < 1.0 and info.start_s > 1e9
    assert bag_info(tmp_path / "f.bag").messages == sum(t.messages for t in info.topics)


def test_estimates_bag_names_keep_runs_as_written(tmp_path: Path) -> None:
    frame = _table().assign(run="007")
    frame.loc[frame["tag_id"] == 6, "run"] = "2"
    write_estimates_bag(frame, tmp_path / "runs.bag")
    back = read_estimates_bag(tmp_path / "runs.bag")
    assert sorted(map(str, back["run"].unique())) == ["007", "2"] and "channel" not in back.columns


def test_estimates_bag_keeps_orientations_and_says_what_it_cannot_read(tmp_path: Path) -> None:
    frame = _table().drop(columns="status")
    frame[["qx", "qy", "qz", "qw"]] = [0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)]
    write_estimates_bag(frame, tmp_path / "pose.bag")
    back = read_estimates_bag(tmp_path / "pose.bag")
    assert "status" not in back.columns and np.allclose(back["qz"], np.sqrt(0.5))
    # A recording holds no uwbswarm estimate topic: its poses are truth, and the error says how to read them.
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    pose_t = "geometry_msgs/msg/PoseStamped"
    with Writer(tmp_path / "rec.bag") as writer:
        conn = writer.add_connection("/vrpn_client_node/uwb_01/pose", pose_t, typestore=store)
        msg = store.types[pose_t](
            header=store.types["std_msgs/msg/Header"](
                seq=0, stamp=store.types["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="w"
            ),
            pose=store.types["geometry_msgs/msg/Pose"](
                position=store.types["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                orientation=store.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            ),
        )
        writer.write(conn, 1_000_000_000, store.serialize_ros1(msg, pose_t))
    with pytest.raises(
        DatasetError, match=r"rec.bag: no uwbswarm estimate topic .*/vrpn_client_node/uwb_01/pose"
    ):
        read_estimates(tmp_path / "rec.bag")
    with pytest.raises(DatasetError, match="no such bag"):
        read_estimates(tmp_path / "none.bag")


def test_write_estimates_by_suffix_and_bad_cases(tmp_path: Path) -> None:
    out = write_estimates(_table(), tmp_path / "f.bag")
    assert out == [tmp_path / "f.bag"] and not list(tmp_path.glob(".*part*"))
    with pytest.raises(DatasetError, match="keyed by epoch"):
        write_estimates_bag(_table().rename(columns={"t": "epoch"}), tmp_path / "e.bag")
    (tmp_path / "d.bag").mkdir()
    with pytest.raises(DatasetError, match="not a file"):
        write_estimates_bag(_table(), tmp_path / "d.bag")


@pytest.mark.parametrize("ros2", [False, True])
def test_a_bag_of_poses_alone_is_a_truth_source(
    tmp_path: Path, ros2: bool, capsys: pytest.CaptureFixture[str]
) -> None:
    """uwbswarm's own output bag (no UWB topic) serves as truth: fixes scored against themselves."""
    from uwbswarm.cli.main import main

    frame = _table()
    target = tmp_path / ("fixes" if ros2 else "fixes.bag")
    write_estimates_bag(frame, target, ros2=ros2)
    fixes = tmp_path / "fixes.csv"
    frame.to_csv(fixes, index=False)
    argv = [
        "evaluate",
        "--fixes",
        str(fixes),
        "--truth",
        f"{target}:/uwbswarm/tag5/pose=5",
        "--format",
        "json",
    ]
    assert main(argv) == 0
    import json

    report = json.loads(capsys.readouterr().out)
    assert report["overlap"]["n_matched"] == 5 and report["overlap"]["without_truth"] == ["tag_id=6"]
    assert report["groups"][0]["3d"]["rmse"] < 1e-6
    # The bag serves as the fixes too: the rows with a position (the table's NaN row is not in the bag).
    argv[2] = str(target)
    assert main(argv) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["overlap"]["n_matched"] == 4 and again["overlap"]["n_no_estimate"] == 0
    assert again["groups"][0]["3d"]["rmse"] < 1e-6


def test_bag_convert_of_a_bag_of_poses_alone_writes_its_truth(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from uwbswarm.cli.main import main

    target = tmp_path / "fixes.bag"
    write_estimates_bag(_table(), target)
    out = tmp_path / "tables"
    assert main(["bag", "convert", str(target), "-o", str(out), "--truth", "/uwbswarm/tag6/pose=6"]) == 0
    assert [p.name for p in out.iterdir()] == ["truth.csv"]
    truth = pd.read_csv(out / "truth.csv")
    assert truth["tag_id"].tolist() == [6] * 5 and np.allclose(truth["x"], np.arange(5.0) + 6)
    capsys.readouterr()
    # Without a pose source named, the estimate topics are the truth of the tags their names carry (it was
    # "topic pattern ... matches no topic", with no word of the pose topics or --truth).
    assert main(["bag", "convert", str(target), "-o", str(tmp_path / "own")]) == 0
    assert "truth from the bag's estimate topics: /uwbswarm/tag5/pose -> tag 5, " in capsys.readouterr().out
    own = pd.read_csv(tmp_path / "own" / "truth.csv")
    assert own.groupby("tag_id").size().to_dict() == {5: 4, 6: 5}  # the NaN row is not in the bag
    # Several trajectories of a tag (one per channel): which is the truth is the user's, and the one error
    # line names the pose topics and --truth.
    channels = tmp_path / "channels.bag"
    write_estimates_bag(pd.concat([_table().assign(channel=2), _table().assign(channel=3)]), channels)
    assert main(["bag", "convert", str(channels), "-o", str(tmp_path / "none")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "matches no topic" in err and "/uwbswarm/ch2/tag5/pose, " in err
    assert "(a bag of poses alone is read as truth with --truth TOPIC=ID)" in err
    assert not (tmp_path / "none").exists()
    # A topic pattern that matches none is still an error.
    argv = ["bag", "convert", str(target), "-o", str(tmp_path / "typo"), "--truth", "/uwbswarm/tag6/pose=6"]
    assert main([*argv, "--topic-pattern", "/typo/{a}/{b}"]) == 1
    assert "'/typo/{a}/{b}' matches no topic" in capsys.readouterr().err


def test_estimate_topics_are_never_the_truth_beside_another_pose_source(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import uwbswarm.io.bag_estimates as be

    own = {"/uwbswarm/tag5/pose": "geometry_msgs/msg/PoseWithCovarianceStamped"}
    monkeypatch.setattr(be, "bag_path", lambda p: p)
    for other, ty in (
        ({}, None),
        ({"/vrpn_client_node/uwb_01/pose": "geometry_msgs/msg/PoseStamped"}, "mocap"),
        ({"/tf": "tf2_msgs/msg/TFMessage"}, "tf"),
    ):
        monkeypatch.setattr(be, "_messages", lambda p, o=other: ({**own, **o}, None))
        assert be.estimate_truth_topics("x.bag") == ({"/uwbswarm/tag5/pose": 5} if ty is None else {}), ty


def test_a_tum_trajectory_is_not_read_back_and_says_what_is(tmp_path: Path) -> None:
    (tmp_path / "f_tag5.tum").write_text("# timestamp tx ty tz qx qy qz qw\n1.0 0 0 0 0 0 0 1\n")
    with pytest.raises(
        DatasetError, match=r"f_tag5.tum: a TUM trajectory holds no tag, status or covariance"
    ):
        read_estimates(tmp_path / "f_tag5.tum")
